# PixARMesh-edgerunner, stage 1 (layout bootstrapping): loss on <bos> pose <sep> only, 100000 iterations.
base: [../common.yaml, ../../models/edgerunner.yaml]
train:
  stage: 1
  max_steps: 100000
  run_dir: runs/front3d/edgerunner/stage1
