# Demo stage 1: layout bootstrapping on the toy world (loss on <bos> pose <sep> only). The pose
# prefix is short, so a large batch is cheap here; batch 32 learns the boxes much faster than 8 or 16
# (old 48-room world: test box IoU 0.21 after 600 steps at batch 32, 0.16 after 900 at batch 16; this
# config on the demo world: 0.26).
base: demo.yaml
train:
  stage: 1
  run_dir: runs/demo/stage1
  max_steps: 600
  global_batch_size: 32
  micro_batch_size: 32
