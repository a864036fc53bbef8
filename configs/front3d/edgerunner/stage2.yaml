# PixARMesh-edgerunner, stage 2 (joint pose-mesh training) from the stage-1 weights, 30000 iterations.
base: [../common.yaml, ../../models/edgerunner.yaml]
train:
  stage: 2
  max_steps: 30000
  init_from: runs/front3d/edgerunner/stage1/checkpoints/last
  run_dir: runs/front3d/edgerunner/stage2
  # micro batch 8 x (prefix 2049 + max_seq_len 40970) tokens: ~437 GiB of decoder activations per GPU
  # without recomputation, ~65 GiB with it (block inputs plus one block; tests/test_config.py estimates it)
  grad_checkpointing: true
