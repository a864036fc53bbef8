# Encoder ablation (paper Table "point-cloud encoder design"): without image features and without context aggregation.
model:
  image_features: false
  context_aggregation: false
