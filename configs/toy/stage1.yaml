# Demo stage 1: layout bootstrapping on the toy world (loss on <bos> pose <sep> only).
base: demo.yaml
train:
  stage: 1
  run_dir: runs/demo/stage1
  max_steps: 600
