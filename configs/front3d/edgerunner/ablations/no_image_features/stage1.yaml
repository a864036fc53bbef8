# Stage 1 of the edgerunner encoder ablation without pixel-aligned image features.
base: [../../stage1.yaml, switches.yaml]
train:
  run_dir: runs/front3d/edgerunner/ablations/no_image_features/stage1
