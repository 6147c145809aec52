# Stage 11, tried in session 14 and not kept (README model card, "stages 11 and 12": sharper scans,
# more drift through the system; stage 10 stays shipped). Issue 14, item 3, the model on the
# calibrated simulator: every weight of the shipped model (stage 10), one epoch on stage 9's 576
# recordings simulated again with the calibrated near field (1 / r, threshold 0.14; README
# "Against real ultrasonic data"), at stage 9's rate.
#   .venv/bin/egst train --config configs/train_law.yaml --out runs/law-ft
seed: 11
epochs: 1
batch_size: 64
lr: 0.0002
weight_decay: 0.0001
warmup_steps: 100
grad_clip: 1.0
threads: 1
device: auto
motion_noise: [0.04, 0.04, 0.03]   # m, m, rad: the pose head's own errors, as they are fed back to the generator
rotate: true                       # the ring's 12-fold rotational symmetry
init: default                      # stage 10, the model shipped before this stage
learn: all
val_windows: 2048
data:
  worlds: [paper-room, series-1, series-2, l-room, corridor, doorway, cylinders, clutter]
  train_seeds: 72                  # per world: stage 9's 576 recordings of 60 s, simulated again
  val_seeds: 2                     # 16 recordings: calibration of the covariance
  test_seeds: 3
  duration: 60.0
  condition_prob: 0.25             # each of smoke, glass, foam
  dead_sensor_prob: 0.15           # one or two dead sensors in a training recording
  cache_dir: runs/cache
  workers: 2
model:
  window: 3
  d_model: 64
  heads: 4
  encoder_layers: 2
  decoder_layers: 2
  beams_per_query: 8               # 90 query tokens of 4 deg each: half the decoder cost of 4
  range_bins: 50
loss:
  range_nll: 1.0
  confidence_bce: 1.0
  polar_mse: 0.5
  curvature_mse: 0.02
  curvature_neighbours: 1
  pose_nll: 1.0
  pose_huber: 1.0
  pose_mse: 0.5
