# Tiny model for CPU runs and tests: the EdgeRunner variant's structure and switches (post-LN ReLU OPT
# decoder, padded vocabulary, projector LN, bucketed face table, one encoder LN, LN-free context
# aggregator, centre padding), a few thousand times smaller. configs/toy/demo.yaml keeps its own.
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
  vocab_pad_multiple: 64
  norm_position: post
  final_norm: false
  activation: relu
  cond_norm: true
  face_buckets: [1000, 2000, 4000, 8000]
  face_rows: 10
  encoder_kv_norm: false
  encoder_out_norm: false
  context_heads: 8
  context_norm: false
  image_pad: center
  grid_padding: zeros
data:
  object_points: 512
  scene_points: 1024
