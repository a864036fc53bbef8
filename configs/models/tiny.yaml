# Tiny model for CPU runs and tests: same structure as the EdgeRunner variant, a few thousand times smaller.
tokenizer:
  name: edgerunner
  resolution: 64
model:
  image_encoder: random  # a small seeded random DINOv2-reg (32 channels, 2 layers): nothing is downloaded
  image_channels: 32
  encoder_width: 64
  encoder_heads: 4
  num_latents: 16
  latent_dim: 16
  n_layer: 2
  n_embd: 64
  n_head: 4
  max_seq_len: 2048
  max_faces: 512
data:
  object_points: 512
  scene_points: 1024
