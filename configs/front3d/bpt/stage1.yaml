# PixARMesh-bpt, stage 1 (layout bootstrapping): loss on <bos> pose <sep> only, 30000 iterations.
base: [../common.yaml, ../../models/bpt.yaml]
train:
  stage: 1
  max_steps: 30000
  run_dir: runs/front3d/bpt/stage1
