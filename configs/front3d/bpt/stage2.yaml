# PixARMesh-bpt, stage 2 (joint pose-mesh training) from the stage-1 weights, 25000 iterations.
base: [../common.yaml, ../../models/bpt.yaml]
train:
  stage: 2
  max_steps: 25000
  init_from: runs/front3d/bpt/stage1/checkpoints/last
  run_dir: runs/front3d/bpt/stage2
  # micro batch 8 x (prefix + max_seq_len) tokens: ~115 GiB of decoder activations per GPU without
  # recomputation, ~12 GiB with it (block inputs plus one block; tests/test_config.py estimates it)
  grad_checkpointing: true
