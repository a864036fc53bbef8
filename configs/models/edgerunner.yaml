# EdgeRunner variant at the paper's scale: exactly the module tree of the released EdgeRunner base
# (zx1239856/edgerunner + edgerunner-pc-encoder) and of PixARMesh-EdgeRunner, so
# `pixarmesh import-weights edgerunner` output loads into it strictly (official-weights.md §1(a), §3).
# Decoder: HF OPT 24 x 1536 x 16 heads, post-LN with ReLU and no final LayerNorm; learned positions
# for the 2049-token prefix + 40970 tokens (43019 rows, no offset); vocabulary 519 padded to 576 rows.
tokenizer:
  name: edgerunner
  resolution: 512
  order: meto  # EdgeRunner's own traversal: the streams the released base was trained on
model:
  conditioning: prefix
  max_seq_len: 40970
  vocab_pad_multiple: 64
  norm_position: post
  final_norm: false
  activation: relu
  cond_norm: true  # projector: LayerNorm(Linear(64 -> 1536))
  face_buckets: [1000, 2000, 4000, 8000]  # 0 unknown, 1: 1-1000, 2: 1001-2000, 3: 2001-4000, 4: 4001-8000, 5: > 8000
  face_rows: 10
  face_count_dropout: 1.0  # PixARMesh always feeds face row 0 (unknown), in training too
  encoder_kv_norm: false  # one LayerNorm on the point features, none before the output Linear
  encoder_out_norm: false
  context_heads: 8  # MHA(64, 8 heads) with a residual, no LayerNorm
  context_norm: false
  image_pad: center  # DINOv2-with-registers-small on the image centre-padded to a multiple of 28
  grid_padding: zeros
