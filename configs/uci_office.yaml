# The office of eval.bench.sim_calibration: the best the search found (session 14, README "Against
# real ultrasonic data") for the simulator's calibrated range law:
#   .venv/bin/python -m eval.bench.office_search ../shared/data/ultrasonic/uci-wall-following-24.csv \
#       --out runs/office.yaml --trials 300 --refine 150 --seed 4 --duration 300 --shapes doorway
# (run with the detection threshold at 0.145; the default, 0.14, keeps it at 9 of 12 on seeds 0-2).
# A 4.6 x 4.2 m plaster room with two doorways (one onto a corridor whose far wall is 3.6 m out,
# one onto an alcove 1.2 m deep), two pilasters against its left wall, and a metal cabinet and a
# small wooden stool inside, clear of the wall-following lane. Until session 14 the bench's office
# was a hand-built 6.5 x 5.5 m one (git show 7ea2776:configs/uci_office.yaml).
room: [4.594, 4.226]
walls: plaster
openings:
- {side: bottom, span: [1.416, 3.044], beyond: 3.644}
- {side: left, span: [1.686, 2.82], beyond: 1.167}
pieces:
- {name: pilaster-1, material: plaster, polygon: [[0.0, 0.165], [0.134, 0.165], [0.134, 0.778], [0.0, 0.778]]}
- {name: stool, material: wood, circle: [2.025, 2.658, 0.154]}
- {name: cabinet, material: metal, polygon: [[2.651, 1.322], [2.822, 2.239], [2.028, 2.387], [1.857, 1.47]]}
- {name: pilaster-2, material: plaster, polygon: [[0.0, 3.291], [0.127, 3.291], [0.127, 3.596], [0.0, 3.596]]}
