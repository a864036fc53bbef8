# BPT variant at the paper's scale: exactly the module tree of the released BPT base
# (zx1239856/bpt-8-16-500m + miche-encoder-bpt) and of PixARMesh-BPT, so `pixarmesh import-weights bpt`
# output loads into it strictly (official-weights.md §1(b), §1(d), §3.3, §3.4).
# Decoder: x-transformers 1.26.6, 24 x 1024 x 16 heads of 64, pre-LN with a final LayerNorm, GEGLU 4x,
# cosine-similarity attention (qk-norm x 10) without biases, 4 memory key/values in cross-attention,
# a biased head over 5124 ids padded to 5184 rows. BPT's start vector and block/offset/special-block
# vectors are folded into the <bos> and id-range rows of the token table by the importer, and its
# positions (first code at 0, none for the start vector) into wpe: 10000 + 1 rows.
# Encoder: Michelangelo's perceiver (257 queries of 768, 1 cross + 8 self-attention blocks, 12 heads,
# plain GELU MLPs, Fourier features 2^k without pi), its 768-d output is the condition.
tokenizer:
  name: bpt
  resolution: 128
  blocks_per_axis: 8
  reference_compat: true  # BPT's own serializer: the streams the released base was trained on
model:
  encoder_width: 768
  encoder_heads: 12
  num_latents: 257
  encoder_self_layers: 8
  encoder_ff: gelu  # plain GELU MLPs (c_fc 3072, c_proj), not GEGLU
  fourier_include_pi: false  # frequencies 2^k (Michelangelo include_pi=False)
  encoder_kv_norm: false  # one LayerNorm on the point data (cross_attn.ln_2)
  encoder_out_norm: true  # ln_post
  latent_proj: false  # no projection to 64: the condition is 768-d
  latent_dim: 768
  context_heads: 8  # MHA(768, 8 heads) with a residual, no LayerNorm, shape embedding not aggregated
  context_norm: false
  context_skip_first: true
  conditioning: cross_attention
  n_layer: 24
  n_embd: 1024
  n_head: 16
  head_dim: 64
  max_seq_len: 10001  # <bos> (the start vector) + abs_pos_emb's 10000 positions
  mlp: geglu  # BPT's decoder feed-forward is gated (GLU, value half first, GELU gate, 4x)
  vocab_pad_multiple: 64  # 5124 ids -> 5184 rows
  attn_qk_norm_scale: 10
  cross_mem_kv: 4
  attn_bias: false
  lm_head_bias: true
  cond_head_proj: true  # shape embedding (latent 0) and latents 1..256 have their own projections
  image_pad: center  # DINOv2-with-registers-small on the image centre-padded to a multiple of 28
  grid_padding: zeros
data:
  object_points: 4096
  point_normals: true
  normal_estimator: knn  # the official code's Open3D KNN-30 normals on the sampled points (unoriented)
