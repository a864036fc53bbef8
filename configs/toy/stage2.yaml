# Demo stage 2: full pose + mesh sequence, initialized from the demo's stage-1 weights.
base: demo.yaml
train:
  stage: 2
  run_dir: runs/demo/stage2
  init_from: runs/demo/stage1/checkpoints/last
  max_steps: 300
