# BPT variant at the paper's scale: 257 latents of width 768 (1 cross + 8 self-attention layers),
# decoder 24 x 1024 x 16 heads with cross-attention to the latents; 4096 object points with Open3D KNN normals.
tokenizer:
  name: bpt
  resolution: 128
  blocks_per_axis: 8
model:
  encoder_width: 768
  encoder_heads: 12
  num_latents: 257
  encoder_self_layers: 8
  conditioning: cross_attention
  n_layer: 24
  n_embd: 1024
  n_head: 16
  max_seq_len: 10240
  mlp: geglu  # BPT's decoder feed-forward is gated (GEGLU, 4x)
data:
  object_points: 4096
  point_normals: true
  normal_estimator: knn  # the official code's Open3D KNN-30 normals on the sampled points (unoriented)
