# Toy world with a tiny BPT-style model (cross-attention conditioning, BPT tokens).
base: tiny.yaml
tokenizer:
  name: bpt
  resolution: 64
  blocks_per_axis: 4
model:
  conditioning: cross_attention
  encoder_self_layers: 1
train:
  run_dir: runs/toy/bpt_tiny
