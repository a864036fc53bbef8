# PixARMesh-edgerunner, stage 1 (layout bootstrapping): loss on <bos> pose <sep> only, 100000 iterations,
# starting, as the paper does, from the released EdgeRunner base imported once with
#   pixarmesh import-weights edgerunner zx1239856/edgerunner --encoder zx1239856/edgerunner-pc-encoder \
#       --out runs/front3d/edgerunner/base
base: [../common.yaml, ../../models/edgerunner.yaml]
train:
  stage: 1
  max_steps: 100000
  init_from: runs/front3d/edgerunner/base
  run_dir: runs/front3d/edgerunner/stage1
