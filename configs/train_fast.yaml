# Stage 8 (issue 11, lever 5: data closer to real robots): the shipped pose head (stage 7) trained
# along sequences as stage 7 was, on recordings whose robots drive up to twice as fast. Along the
# real Freiburg 101 trajectory stage 7's head answers true forward steps of 13-18 cm a frame
# (0.4-0.55 m/s, the Freiburg robots' cruise) with 5-6 cm; the simulator's robot (top speed
# 0.5 m/s, legs cruising at 0.4-1 of it, in rooms of 5-10 m) seldom drives that fast.
#   .venv/bin/egst train --config configs/train_fast.yaml --out runs/fast-ft
# Result (session 12): not shipped: the forward ratio on validation recordings 0.73 -> 0.84, but the
# per-frame translation and yaw errors grew a little and the ATE moved both ways (README model card,
# "Tried in session 12"). 151 s on one process, data generation (18 s) included.
seed: 8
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
init: default                      # stage 7, the model shipped before this stage
learn: pose
sequence: 15                       # frames per sequence
val_windows: 2048
data:
  worlds: [paper-room, series-1, series-2, l-room, corridor, doorway, cylinders, clutter]
  train_seeds: 12                  # per world: 96 recordings of 60 s
  val_seeds: 2                     # 16 recordings: calibration of the yaw gain and the covariance
  test_seeds: 3
  duration: 60.0
  condition_prob: 0.25             # each of smoke, glass, foam
  dead_sensor_prob: 0.15           # one or two dead sensors in a training recording
  robot_speed: [0.5, 1.0]          # m/s top speed per recording (the simulator's robot: 0.5)
  cache_dir: runs/cache
  workers: 2
model:
  window: 3
  d_model: 64
  heads: 4
  encoder_layers: 2
  decoder_layers: 2
  beams_per_query: 8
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
