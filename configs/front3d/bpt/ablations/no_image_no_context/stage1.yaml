# Stage 1 of the bpt encoder ablation without image features and without context aggregation.
base: [../../stage1.yaml, switches.yaml]
# Its base is imported with this config, so the ablated model's tree:
#   pixarmesh import-weights bpt zx1239856/bpt-8-16-500m --encoder zx1239856/miche-encoder-bpt \
#       --config configs/front3d/bpt/ablations/no_image_no_context/stage1.yaml --out runs/front3d/bpt/ablations/no_image_no_context/base
train:
  init_from: runs/front3d/bpt/ablations/no_image_no_context/base
  run_dir: runs/front3d/bpt/ablations/no_image_no_context/stage1
