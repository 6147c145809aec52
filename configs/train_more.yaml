# Stage 9 (issue 11, lever 5: more data, more steps): every weight of the shipped model (stage 7)
# two more epochs on three times the recordings (the 192 of stages 1-7 and 384 new seeds), at
# two thirds of stage 5's rate; the generator has only ever seen 192 recordings.
#   .venv/bin/egst train --config configs/train_more.yaml --out runs/more-ft
# Starts from the shipped stage 7 (init: default, sha256 0ab14bbb9e9a). Result (runs/more-ft, sha256
# aec6795efcbe): 31.8 min on one CPU process beside other jobs (data generation, 576 + 16
# recordings, included); validation scan loss 3.26 (stage 7) -> 3.15 (each stage samples 2048
# windows of the same 16 validation recordings).
seed: 9
epochs: 2
batch_size: 64
lr: 0.0002
weight_decay: 0.0001
warmup_steps: 100
grad_clip: 1.0
threads: 1
device: auto
motion_noise: [0.04, 0.04, 0.03]   # m, m, rad: the pose head's own errors, as they are fed back to the generator
rotate: true                       # the ring's 12-fold rotational symmetry
init: default                      # stage 7, the model shipped before this stage
learn: all
val_windows: 2048
data:
  worlds: [paper-room, series-1, series-2, l-room, corridor, doorway, cylinders, clutter]
  train_seeds: 72                  # per world: 576 recordings of 60 s (seeds 0-23 as before, 48 new), about 103,700 frames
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
