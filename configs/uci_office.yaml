# The office of eval.bench.sim_calibration: an L-shaped room (session 16, README "Against real
# ultrasonic data"). The real robot turns left once a lap, where its followed-wall sensor loses the
# wall, and closes on walls ahead at 0.137 m/s (the bench's default speed, read off the real front
# sensor); the search over L-shaped offices at that speed found it:
#   .venv/bin/python -m eval.bench.office_search ../shared/data/ultrasonic/uci-wall-following-24.csv \
#       --out runs/office.yaml --trials 350 --refine 200 --seed 75 --duration 300 --shapes doorway closed --l-room
# (run as a runs/-only script before --l-room was written; the same search). A 4.2 x 7.1 m plaster
# room with its top-right corner (1.2 x 1.4 m) cut away, units against two walls (foam brick,
# metal, plaster), a small metal cabinet and two round pieces (foam brick, wood) inside, clear of
# the wall-following lane. Session 14's rectangular office: git show a239d9a:configs/uci_office.yaml.
room: [4.166, 7.087]
walls: plaster
openings: []
pieces:
- name: wall-1
  material: foam_brick
  polygon:
  - [0.769, 6.816]
  - [1.768, 6.816]
  - [1.768, 7.087]
  - [0.769, 7.087]
- name: round-2
  material: foam_brick
  circle: [2.494, 3.095, 0.285]
- name: box-3
  material: metal
  polygon:
  - [2.354, 1.691]
  - [2.659, 2.037]
  - [2.389, 2.276]
  - [2.083, 1.931]
- name: round-4
  material: wood
  circle: [1.763, 3.784, 0.177]
- name: wall-5
  material: metal
  polygon:
  - [2.88, 0.0]
  - [3.831, 0.0]
  - [3.831, 0.385]
  - [2.88, 0.385]
- name: wall-6
  material: plaster
  polygon:
  - [0.124, 0.0]
  - [0.728, 0.0]
  - [0.728, 0.336]
  - [0.124, 0.336]
notch:
  corner: top-right
  size: [1.214, 1.434]
