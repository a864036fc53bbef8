# Toy world with a tiny BPT model: the released BPT's structure and switches (configs/models/bpt.yaml:
# x-transformers decoder with qk-norm, memory K/V, bias-free attention, biased head, padded vocabulary,
# a head projection for latent 0; Michelangelo encoder without pi, plain GELU MLPs, no latent
# projection; context aggregator that skips latent 0), a few thousand times smaller.
base: tiny.yaml
tokenizer:
  name: bpt
  resolution: 64
  blocks_per_axis: 4
  reference_compat: true
model:
  conditioning: cross_attention
  encoder_self_layers: 1
  encoder_ff: gelu
  fourier_include_pi: false
  encoder_kv_norm: false
  encoder_out_norm: true
  latent_proj: false
  latent_dim: 64  # = encoder_width: the encoder's output is the condition
  context_heads: 8
  context_norm: false
  context_skip_first: true
  norm_position: pre
  final_norm: true
  activation: gelu
  mlp: geglu
  cond_norm: false
  cond_head_proj: true
  attn_qk_norm_scale: 10
  cross_mem_kv: 4
  head_dim: 64  # x-transformers' default at any width, as the released decoder
  attn_bias: false
  lm_head_bias: true
  vocab_pad_multiple: 64
  face_buckets: []
  face_rows: 0
  image_pad: center
  grid_padding: zeros
data:
  point_normals: true
train:
  run_dir: runs/toy/bpt_tiny
