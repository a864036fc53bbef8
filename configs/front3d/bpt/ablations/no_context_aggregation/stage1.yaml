# Stage 1 of the bpt encoder ablation without scene context aggregation.
base: [../../stage1.yaml, switches.yaml]
# Its base is imported with this config, so the ablated model's tree:
#   pixarmesh import-weights bpt zx1239856/bpt-8-16-500m --encoder zx1239856/miche-encoder-bpt \
#       --config configs/front3d/bpt/ablations/no_context_aggregation/stage1.yaml --out runs/front3d/bpt/ablations/no_context_aggregation/base
train:
  init_from: runs/front3d/bpt/ablations/no_context_aggregation/base
  run_dir: runs/front3d/bpt/ablations/no_context_aggregation/stage1
