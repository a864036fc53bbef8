# Stage 1 of the edgerunner encoder ablation without pixel-aligned image features.
base: [../../stage1.yaml, switches.yaml]
# Its base is imported with this config, so the ablated model's tree:
#   pixarmesh import-weights edgerunner zx1239856/edgerunner --encoder zx1239856/edgerunner-pc-encoder \
#       --config configs/front3d/edgerunner/ablations/no_image_features/stage1.yaml --out runs/front3d/edgerunner/ablations/no_image_features/base
train:
  init_from: runs/front3d/edgerunner/ablations/no_image_features/base
  run_dir: runs/front3d/edgerunner/ablations/no_image_features/stage1
