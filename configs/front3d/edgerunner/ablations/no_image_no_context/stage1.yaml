# Stage 1 of the edgerunner encoder ablation without image features and without context aggregation.
base: [../../stage1.yaml, switches.yaml]
train:
  run_dir: runs/front3d/edgerunner/ablations/no_image_no_context/stage1
