# Toy world on CPU with the tiny model: the demo and the smoke tests.
base: ../models/tiny.yaml
data:
  root: data/toy
  num_workers: 0
train:
  run_dir: runs/toy/tiny
  max_steps: 200
  global_batch_size: 8
  micro_batch_size: 8
  warmup_steps: 20
  lr: 1e-3
  min_lr: 1e-4
  log_every: 10
  val_every: 100
  save_every: 100
