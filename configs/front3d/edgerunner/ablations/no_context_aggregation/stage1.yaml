# Stage 1 of the edgerunner encoder ablation without scene context aggregation.
base: [../../stage1.yaml, switches.yaml]
train:
  run_dir: runs/front3d/edgerunner/ablations/no_context_aggregation/stage1
