# Demo stage 1: layout bootstrapping on the toy world (loss on <bos> pose <sep> only). The pose
# prefix is short, so a larger batch is cheap here and learns the boxes much faster than batch 8.
base: demo.yaml
train:
  stage: 1
  run_dir: runs/demo/stage1
  max_steps: 900
  global_batch_size: 16
  micro_batch_size: 16
