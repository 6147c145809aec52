# The ablation on real building geometry (reported apart from the synthetic table): CARMEN logs turned
# into recordings by `egst carmen-to-bag` (eval.data.real_geometry: the building's map from the real scans at
# the corrected poses, the robot's real trajectory, our simulated sensors along it). First make the bags:
#   egst carmen-to-bag ../shared/data/carmen/intel-corrected.log.gz --out runs/realgeo/intel-90s --duration 90 --seed 300101
#   egst carmen-to-bag ../shared/data/carmen/freiburg-079-corrected.log.gz --out runs/realgeo/fr079-90s --duration 90 --seed 300102
#   egst carmen-to-bag ../shared/data/carmen/intel-corrected.log.gz --out runs/realgeo/intel-90s-b --duration 90 --seed 300103
#   egst carmen-to-bag ../shared/data/carmen/freiburg-079-corrected.log.gz --out runs/realgeo/fr079-90s-b --duration 90 --seed 300104
# (the -b bags: the same stretches and the robots' same ODOM, another draw of the simulated ring and gyro:
# a 1e-6 change in the front end's outputs moved Intel's full fused ATE 0.220 -> 0.361 m, so two
# recordings are a draw, not a measurement)
# then: egst ablate --config configs/ablation_real.yaml --out runs/ablation-real
# Buildings nobody on the project designed and no model trained on; recorded bags have no foam/glass/smoke
# variants, so every row runs clean.
recordings:
  - {bag: runs/realgeo/intel-90s}
  - {bag: runs/realgeo/fr079-90s}
  - {bag: runs/realgeo/intel-90s-b}
  - {bag: runs/realgeo/fr079-90s-b}

frontend: default
mapper: configs/map_default.yaml

rows:
  truth: [clean]
  ideal-scans: [clean]
  scans-at-truth: [clean]       # the generated scans at the true poses: their map without drift
  lidar: [clean]
  sonar-cone: [clean]
  forward-map: [clean]          # the raw echoes, forward sensor model, at the true poses (issue 11 lever 6)
  paper: [clean]
  kiss-icp: [clean]
  full: [clean]
  wheel: [clean]                # classical odometry (issue 13): composed ...
  wheel-imu: [clean]
  fused: [clean]                # learned + wheel + gyro, composed
  full-wheel: [clean]           # ... and through the full back end
  full-wheel-imu: [clean]
  full-fused: [clean]
  no-scan-to-map: [clean]
  no-loops: [clean]

lidar:                          # as configs/ablation.yaml
  loop_every: 10
  loop_candidates: 1
lidar_scan_every: 2

figures:
  enabled: true
  frames: []
