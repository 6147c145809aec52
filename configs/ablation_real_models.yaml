# Front ends compared on real building geometry: the rows that depend on the front end, on ten
# recordings (five buildings, two draws of the simulated ring and gyro each), because four were too
# few: a 1e-6 change in the front end's outputs moved one recording's fused ATE by 0.14 m
# (configs/ablation_real.yaml). Session 16: stage 14 against the shipped stage 10 (README, model card).
# The bags (the first four are configs/ablation_real.yaml's):
#   egst carmen-to-bag ../shared/data/carmen/intel-corrected.log.gz --out runs/realgeo/intel-90s --duration 90 --seed 300101
#   egst carmen-to-bag ../shared/data/carmen/freiburg-079-corrected.log.gz --out runs/realgeo/fr079-90s --duration 90 --seed 300102
#   egst carmen-to-bag ../shared/data/carmen/intel-corrected.log.gz --out runs/realgeo/intel-90s-b --duration 90 --seed 300103
#   egst carmen-to-bag ../shared/data/carmen/freiburg-079-corrected.log.gz --out runs/realgeo/fr079-90s-b --duration 90 --seed 300104
#   egst carmen-to-bag ../shared/data/carmen/freiburg-101-corrected.log.gz --out runs/realgeo/fr101-90s --duration 90 --seed 300105
#   egst carmen-to-bag ../shared/data/carmen/seattle-corrected.log.gz --out runs/realgeo/seattle-90s --duration 90 --seed 300106
#   egst carmen-to-bag ../shared/data/carmen/infinite-corridor-corrected.log.gz --out runs/realgeo/corridor-90s --duration 90 --seed 300107
#   egst carmen-to-bag ../shared/data/carmen/freiburg-101-corrected.log.gz --out runs/realgeo/fr101-90s-b --duration 90 --seed 300108
#   egst carmen-to-bag ../shared/data/carmen/seattle-corrected.log.gz --out runs/realgeo/seattle-90s-b --duration 90 --seed 300109
#   egst carmen-to-bag ../shared/data/carmen/infinite-corridor-corrected.log.gz --out runs/realgeo/corridor-90s-b --duration 90 --seed 300110
# then, once per model (a copy of this file with its `frontend:` line changed):
#   egst ablate --config configs/ablation_real_models.yaml --out runs/ablation-real-models
# Compare per recording and in % of path: the corridor's 90 m paths dominate any mean in metres.
recordings:
  - {bag: runs/realgeo/intel-90s}
  - {bag: runs/realgeo/fr079-90s}
  - {bag: runs/realgeo/intel-90s-b}
  - {bag: runs/realgeo/fr079-90s-b}
  - {bag: runs/realgeo/fr101-90s}
  - {bag: runs/realgeo/seattle-90s}
  - {bag: runs/realgeo/corridor-90s}
  - {bag: runs/realgeo/fr101-90s-b}
  - {bag: runs/realgeo/seattle-90s-b}
  - {bag: runs/realgeo/corridor-90s-b}

frontend: default
mapper: configs/map_default.yaml
figures: {enabled: false, frames: []}

rows:
  full: [clean]
  full-fused: [clean]           # learned + wheel + gyro through the full back end
  fused: [clean]                # learned + wheel + gyro, composed
  paper: [clean]
  scans-at-truth: [clean]
