# Stage 2 of the bpt encoder ablation without pixel-aligned image features.
base: [../../stage2.yaml, switches.yaml]
train:
  init_from: runs/front3d/bpt/ablations/no_image_features/stage1/checkpoints/last
  run_dir: runs/front3d/bpt/ablations/no_image_features/stage2
