# The office of eval.bench.sim_calibration: an L-shaped room (session 16, README "Against real
# ultrasonic data"). The real robot turns left once a lap, where its followed-wall sensor loses the
# wall, and closes on walls ahead at 0.137 m/s (the bench's default speed, read off the real front
# sensor); the search over L-shaped offices at that speed, settled at the bench's 600 s on three
# noise seeds, found it (this exact file):
#   .venv/bin/python -m eval.bench.office_search ../shared/data/ultrasonic/uci-wall-following-24.csv \
#       --out runs/office.yaml --trials 350 --refine 200 --seed 75 --duration 300 \
#       --shapes doorway closed --l-room --speed 0.137 --settle 22 --settle-seed 1
# A 4.2 x 7.1 m plaster room with its top-right corner (1.3 x 1.4 m) cut away, three units against
# the top and bottom walls (foam brick, metal, metal), a small metal cabinet and two round pieces
# (foam brick, wood) inside, clear of the wall-following lane. Session 14's rectangular office:
# git show a239d9a:configs/uci_office.yaml.
room: [4.166, 7.087]
walls: plaster
openings: []
pieces:
- name: wall-1
  material: foam_brick
  polygon:
  - [0.833, 6.825]
  - [1.739, 6.825]
  - [1.739, 7.087]
  - [0.833, 7.087]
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
  circle: [1.748, 3.862, 0.212]
- name: wall-5
  material: metal
  polygon:
  - [2.916, 0.0]
  - [3.897, 0.0]
  - [3.897, 0.386]
  - [2.916, 0.386]
- name: wall-6
  material: metal
  polygon:
  - [0.128, 0.0]
  - [0.668, 0.0]
  - [0.668, 0.278]
  - [0.128, 0.278]
notch:
  corner: top-right
  size: [1.3, 1.425]
