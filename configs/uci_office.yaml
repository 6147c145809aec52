# An office for eval.bench.sim_calibration, found by
#   python -m eval.bench.office_search ../shared/data/ultrasonic/uci-wall-following-24.csv --out configs/uci_office.yaml --trials 360 --refine 240 --seed 0 --duration 300
# Score (worst relative error of no echo, flicker, 10 range bins; bench seed 0): 53 %, at 0.0-0.5 m.
room: [4.208, 5.078]
walls: plaster
pieces:
- name: wall-1
  material: metal
  polygon:
  - [1.099, 0.0]
  - [1.812, 0.0]
  - [1.812, 0.162]
  - [1.099, 0.162]
- name: wall-2
  material: metal
  polygon:
  - [0.0, 3.591]
  - [0.295, 3.591]
  - [0.295, 4.824]
  - [0.0, 4.824]
- name: box-3
  material: foam_brick
  polygon:
  - [1.921, 2.143]
  - [2.595, 2.575]
  - [2.285, 3.058]
  - [1.611, 2.626]
- name: wall-4
  material: metal
  polygon:
  - [2.485, 0.0]
  - [3.616, 0.0]
  - [3.616, 0.248]
  - [2.485, 0.248]
