# The office of eval.bench.sim_calibration, hand-built (it was sim_calibration.office(6.5, 5.5)
# until 1146dc4): plaster walls, a wooden door and cupboard along them; a desk, chair, cabinet,
# pillar, round table and waste bin inside, clear of the wall-following lane.
# It has more of the 12 scored statistics within 20 % of the real ring's (5: no echo, flicker,
# 0.5-1, 1.5-2, 2.5-3 m) than any office eval.bench.office_search found within its rules (README,
# "Against real ultrasonic data").
room: [6.5, 5.5]
walls: plaster
pieces:
- {name: door, material: wood, polygon: [[1.5, 5.5], [2.4, 5.5]]}
- {name: cupboard, material: wood, polygon: [[6.2, 1.8], [6.5, 1.8], [6.5, 3.0], [6.2, 3.0]]}
- {name: desk, material: wood, polygon: [[2.0, 1.9], [3.6, 1.9], [3.6, 2.7], [2.0, 2.7]]}
- {name: cabinet, material: metal, polygon: [[3.9, 2.2], [4.5, 2.2], [4.5, 3.0], [3.9, 3.0]]}
- {name: pillar, material: plaster, polygon: [[1.5, 3.0], [1.8, 3.0], [1.8, 3.3], [1.5, 3.3]]}
- {name: chair, material: foam_brick, polygon: [[2.4, 1.4], [2.85, 1.4], [2.85, 1.85], [2.4, 1.85]]}
- {name: table, material: wood, circle: [4.6, 3.7, 0.35]}
- {name: bin, material: metal, circle: [1.7, 1.7, 0.2], sides: 12}
