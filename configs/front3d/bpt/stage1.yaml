# PixARMesh-bpt, stage 1 (layout bootstrapping): loss on <bos> pose <sep> only, 30000 iterations,
# starting, as the paper does, from the released BPT base imported once with
#   pixarmesh import-weights bpt zx1239856/bpt-8-16-500m --encoder zx1239856/miche-encoder-bpt \
#       --out runs/front3d/bpt/base
base: [../common.yaml, ../../models/bpt.yaml]
train:
  stage: 1
  max_steps: 30000
  init_from: runs/front3d/bpt/base
  run_dir: runs/front3d/bpt/stage1
