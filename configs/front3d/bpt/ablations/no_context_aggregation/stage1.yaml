# Stage 1 of the bpt encoder ablation without scene context aggregation.
base: [../../stage1.yaml, switches.yaml]
train:
  run_dir: runs/front3d/bpt/ablations/no_context_aggregation/stage1
