# The ablation / comparison table (eval.ablation.AblationConfig):
#   egst ablate --config configs/ablation.yaml --out runs/ablation
# Every row runs on the same recordings; "clean" is the recording as simulated, foam / glass / smoke the
# same world seed and trajectory with dark foam walls, glass walls or smoke clouds.

# Held out: world seeds 300001.. lie in none of the front end's splits (frontend/data.py: train 0..,
# validation 100000.., test 200000..); the run refuses a seed that the model's model.json says it
# trained or calibrated on.
recordings:
  - {world: paper-room, seed: 300001, duration: 60}
  - {world: series-2, seed: 300002, duration: 60}
  - {world: l-room, seed: 300003, duration: 60}

frontend: default               # the shipped model egst_graph/models/default; or a model path; or oracle
mapper: configs/map_default.yaml

rows:                           # method: the conditions it runs in (table order)
  truth: [clean]
  ideal-scans: [clean]
  lidar: [clean, foam, glass, smoke]
  sonar-cone: [clean, foam, glass, smoke]
  paper: [clean]
  kiss-icp: [clean]
  full: [clean, foam, glass, smoke]
  fixed-cov: [clean]
  no-scan-to-map: [clean]
  no-echo: [clean]
  no-loops: [clean]

lidar:                          # eval.lidar_baseline.BaselineConfig; defaults unless set here
  loop_every: 10                # loop closure tried every 10 scans (1 s) against the nearest submap: a third
  loop_candidates: 1            # of the default's compute, same ATE within 1 mm on a 60 s room run (see below)

sonar:
  resolution: 0.05              # m, as the back end's grid
  no_echo_free: true            # a silent sensor frees its cone

figures:
  enabled: true
  frames: []                    # Fig. 4 frames of the first recording; empty = three spread over it
