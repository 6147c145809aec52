# An open office that eval.bench.office_search found (not the bench's default), by
#   python -m eval.bench.office_search ../shared/data/ultrasonic/uci-wall-following-24.csv --out configs/uci_office_open.yaml --trials 160 --refine 140 --seed 0 --duration 600 --shapes closed doorway open-side
# before the search kept a mutated piece within SIZE: round-4 is a pole 4.8 cm across (a coat stand's
# or floor lamp's), which the search's rules (0.3-1.6 m) now refuse. Its bottom side is open onto a
# larger space (nothing in range), the follower following a row of two plaster wall stubs there
# (a 1.68 m opening between them). Bench (weave 0.05 m, 4-6 s, 600 s), seeds 0 / 1 / 2: 7 / 7 / 7 of
# 12 within 20 % (no echo 12.9 %, flicker 2.5 %; bins 0.5-1, 1-1.5, 1.5-2, 2.5-3, 3.5-4 m); without the
# pole 5 / 5 / 5, with it 0.3 m across 5 / 5 / 6: the fit hangs on the pole, so it does not ship.
room: [4.605, 3.951]
walls: plaster
openings:
- side: bottom
  span: [0.0, 4.605]
pieces:
- name: wall-1
  material: plaster
  polygon:
  - [2.166, 3.528]
  - [3.009, 3.528]
  - [3.009, 3.951]
  - [2.166, 3.951]
- name: box-2
  material: metal
  polygon:
  - [1.888, 1.547]
  - [2.332, 1.622]
  - [2.173, 2.557]
  - [1.73, 2.482]
- name: wall-3
  material: foam_brick
  polygon:
  - [0.0, 2.401]
  - [0.091, 2.401]
  - [0.091, 2.998]
  - [0.0, 2.998]
- name: round-4
  material: wood
  circle: [3.056, 2.004, 0.024]
- name: wall-5
  material: plaster
  polygon:
  - [0.0, 0.0]
  - [1.509, 0.0]
  - [1.509, 0.355]
  - [0.0, 0.355]
- name: wall-6
  material: plaster
  polygon:
  - [3.193, 0.0]
  - [4.605, 0.0]
  - [4.605, 0.451]
  - [3.193, 0.451]
