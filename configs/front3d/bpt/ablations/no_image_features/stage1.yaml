# Stage 1 of the bpt encoder ablation without pixel-aligned image features.
base: [../../stage1.yaml, switches.yaml]
# Its base is imported with this config, so the ablated model's tree:
#   pixarmesh import-weights bpt zx1239856/bpt-8-16-500m --encoder zx1239856/miche-encoder-bpt \
#       --config configs/front3d/bpt/ablations/no_image_features/stage1.yaml --out runs/front3d/bpt/ablations/no_image_features/base
train:
  init_from: runs/front3d/bpt/ablations/no_image_features/base
  run_dir: runs/front3d/bpt/ablations/no_image_features/stage1
