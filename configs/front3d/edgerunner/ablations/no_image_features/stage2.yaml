# Stage 2 of the edgerunner encoder ablation without pixel-aligned image features.
base: [../../stage2.yaml, switches.yaml]
train:
  init_from: runs/front3d/edgerunner/ablations/no_image_features/stage1/checkpoints/last
  run_dir: runs/front3d/edgerunner/ablations/no_image_features/stage2
