# The shipped front end's whole training recipe (README, model card), data generation included:
#   .venv/bin/egst recipe configs/recipe.yaml --out runs/recipe
# Each stage runs its training YAML from the model of the stage named by init (the YAMLs' own
# init: lines name the model shipped when they were written); the data cache is the run folder's,
# so a run from scratch generates its data. Stage 6 of the model card (egst calibrate: the yaw gain
# and temperature on stage 5's weights) is the calibration that now ends every training run, so
# stage 5's run here is stages 5 and 6. Stages 8 and 11-14 were tried and not kept (11-14:
# configs/train_law*.yaml, appended as law-ft from more-seq and law-seq from law-ft; 13 is law-seq
# from more-seq with set: {batch_size: 4} on 2 processes, 14 the same with lr: 0.00003). The shipped
# stages ran on the simulator before session 14's near field; from scratch they run on today's.
stages:
  - {name: default, train: configs/train_default.yaml}                        # 1: both networks
  - {name: pose-ft, train: configs/train_pose_finetune.yaml, init: default}   # 2: pose head, squared loss
  - {name: pose-ft2, train: configs/train_pose_finetune2.yaml, init: pose-ft} # 3: with Huber's back
  - {name: dead-ft, train: configs/train_dead_sensors.yaml, init: pose-ft2}   # 4: dead sensors
  - {name: calib-ft, train: configs/train_calibrated.yaml, init: dead-ft}     # 5 + 6: calibrated simulator
  - {name: seq-ft, train: configs/train_sequence.yaml, init: calib-ft}        # 7: along sequences
  # 9 and 10 were trained on one process; two processes with half the batch each are the same
  # global batch (DDP averages the gradients of the two halves).
  - {name: more-ft, train: configs/train_more.yaml, init: seq-ft, set: {batch_size: 32}}
  - {name: more-seq, train: configs/train_more_sequence.yaml, init: more-ft, set: {batch_size: 4}}
