# Encoder ablation (paper Table "point-cloud encoder design"): without pixel-aligned image features.
model:
  image_features: false
