# The demo's model and schedule on the CPU: the tiny preset widened where a 2-core machine can afford
# it in the demo's 15-minute budget (both stages together ~8 minutes on 2 cores).
base: tiny.yaml
model:
  encoder_width: 128
  num_latents: 32
  latent_dim: 32
  n_layer: 4
  n_embd: 128
  coordinate_init: true  # coordinate tokens start from sine codes of their positions (2x box IoU at 300 steps)
  # the project's own decoder and encoder design, not the released EdgeRunner's switches of tiny.yaml
  # (the demo's numbers in the README were measured with it; post-LN is less forgiving from scratch)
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
data:
  num_workers: 1
  object_points: 256  # fewer points: cheaper steps, and no worse boxes at this scale than 512
  scene_points: 512
train:
  global_batch_size: 8
  micro_batch_size: 8
  lr: 3e-3
  min_lr: 3e-4
  warmup_steps: 30
  log_every: 50
  val_every: 200
  save_every: 200
