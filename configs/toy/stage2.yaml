# Demo stage 2: full pose + mesh sequence, initialized from the demo's stage-1 weights. The ~25 pose
# targets drown among ~550 mesh targets, and stage 2 loses much of the stage-1 boxes: counting each
# pose target 5 times, a stage-1 test box IoU of 0.20 fell to 0.10; at 20 times the demo's 0.26 falls
# to 0.14.
base: demo.yaml
train:
  stage: 2
  run_dir: runs/demo/stage2
  init_from: runs/demo/stage1/checkpoints/last
  max_steps: 400
  lr: 2e-3
  min_lr: 2e-4
  warmup_steps: 10
  pose_loss_weight: 20
