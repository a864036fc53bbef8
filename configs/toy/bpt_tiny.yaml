# Toy world with a tiny BPT-style model (cross-attention conditioning, BPT tokens).
base: tiny.yaml
tokenizer:
  name: bpt
  resolution: 64
  blocks_per_axis: 4
model:
  conditioning: cross_attention
  encoder_self_layers: 1
  # BPT keeps the project's own design here, not the EdgeRunner switches of tiny.yaml
  vocab_pad_multiple: 1
  norm_position: pre
  final_norm: true
  activation: gelu
  cond_norm: false
  face_buckets: []
  face_rows: 0
  encoder_kv_norm: true
  encoder_out_norm: true
  context_heads: 4
  context_norm: true
  image_pad: bottom_right
  grid_padding: border
train:
  run_dir: runs/toy/bpt_tiny
