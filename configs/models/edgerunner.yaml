# EdgeRunner variant at the paper's scale: the schema defaults are this preset (24 x 1536, 16 heads,
# 2048 latents, prefix conditioning); this file names the choices that define it.
tokenizer:
  name: edgerunner
  resolution: 512
  order: meto  # EdgeRunner's own traversal: the streams the released base was trained on
model:
  conditioning: prefix
