# Encoder ablation (paper Table "point-cloud encoder design"): without scene context aggregation.
model:
  context_aggregation: false
