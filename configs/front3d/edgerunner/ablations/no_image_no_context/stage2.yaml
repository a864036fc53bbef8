# Stage 2 of the edgerunner encoder ablation without image features and without context aggregation.
base: [../../stage2.yaml, switches.yaml]
train:
  init_from: runs/front3d/edgerunner/ablations/no_image_no_context/stage1/checkpoints/last
  run_dir: runs/front3d/edgerunner/ablations/no_image_no_context/stage2
