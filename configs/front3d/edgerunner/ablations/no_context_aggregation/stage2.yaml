# Stage 2 of the edgerunner encoder ablation without scene context aggregation.
base: [../../stage2.yaml, switches.yaml]
train:
  init_from: runs/front3d/edgerunner/ablations/no_context_aggregation/stage1/checkpoints/last
  run_dir: runs/front3d/edgerunner/ablations/no_context_aggregation/stage2
