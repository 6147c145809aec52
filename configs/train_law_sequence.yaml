# Stage 12, tried in session 14 and not kept (with stage 11, configs/train_law.yaml): stage 10's
# recipe (the pose head along sequences of 15 frames, its own motions fed back) on stage 11's model
# and data. Stages 13 and 14, tried in session 15 and not kept either: the same from stage 10 (init:
# default), batch_size 4 on each of 2 processes, and stage 14 at lr 3e-5 (README, model card).
#   .venv/bin/egst train --config configs/train_law_sequence.yaml --out runs/law-seq
seed: 12
epochs: 2
batch_size: 8                      # sequences per process: 120 frames
lr: 0.0003
weight_decay: 0.0001
warmup_steps: 30
grad_clip: 1.0
threads: 1
device: auto
motion_noise: [0.04, 0.04, 0.03]   # m, m, rad: the pose head's own errors, as they are fed back to the generator
rotate: true                       # the ring's 12-fold rotational symmetry
init: runs/law-ft/model            # stage 11
learn: pose
sequence: 15                       # frames per sequence
val_windows: 2048
data:
  worlds: [paper-room, series-1, series-2, l-room, corridor, doorway, cylinders, clutter]
  train_seeds: 72                  # per world: stage 11's 576 recordings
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
  pose_sequence: 1.0
