# Demo stage 2: full pose + mesh sequence, initialized from the demo's stage-1 weights, at a lower
# peak learning rate so the mesh loss does not undo what stage 1 learned about the boxes.
base: demo.yaml
train:
  stage: 2
  run_dir: runs/demo/stage2
  init_from: runs/demo/stage1/checkpoints/last
  max_steps: 300
  lr: 1e-3
  min_lr: 1e-4
  warmup_steps: 10
