# The shipped front end (egst_graph/models/default): `egst train --config configs/train_default.yaml --out runs/default`
# Sized to train on 2 CPU cores in about 30 minutes, data generation included.
seed: 0
epochs: 2
batch_size: 64
lr: 0.002
weight_decay: 0.0001
warmup_steps: 100
grad_clip: 1.0
threads: 2
device: auto
motion_noise: [0.03, 0.03, 0.02]   # m, m, rad: what the pose head's own errors look like when fed back
rotate: true                       # the ring's 12-fold symmetry
val_windows: 2048
data:
  worlds: [paper-room, series-1, series-2, l-room, corridor, doorway, cylinders, clutter]
  train_seeds: 40                  # per world: 320 recordings of 60 s, 57,600 frames
  val_seeds: 2
  test_seeds: 3
  duration: 60.0
  condition_prob: 0.25
  cache_dir: runs/cache
  workers: 2
model:
  window: 6                        # K; the paper's 3 is configs/train_paper_k3.yaml
  d_model: 64
  heads: 4
  encoder_layers: 2
  decoder_layers: 2
  beams_per_query: 4
  range_bins: 50
loss:
  range_nll: 1.0
  confidence_bce: 1.0
  polar_mse: 0.5
  curvature_mse: 0.02
  curvature_neighbours: 1
  pose_nll: 1.0
  pose_huber: 1.0
