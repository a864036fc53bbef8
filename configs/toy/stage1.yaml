# Demo stage 1: layout bootstrapping on the toy world (loss on <bos> pose <sep>), plus the first 48
# mesh tokens (identity bootstrapping, off in the paper). The pose prefix is short, so a large batch is
# cheap here; batch 32 learns the boxes much faster than 8 or 16 (old 48-room world: test box IoU 0.21
# after 600 steps at batch 32, 0.16 after 900 at batch 16; this config on the demo world: 0.26 with
# the pose alone).
base: demo.yaml
train:
  stage: 1
  # The start of `mesh <eos>` names the object; 600 steps at batch 32 see 6x the objects of stage 2,
  # so stage 2 starts from a model that reads which mesh it is from the points. Right after this stage,
  # 28 of 39 test objects start as a model of the right class. Val loss after a stage 2 without its
  # head weight: 0.23 with 48 tokens, 0.96 with the pose alone; test objects whose generated mesh
  # starts as the right model's: 10 of 39 with 48, 0 with the pose alone (17 with the demo's stage 2).
  # (48 rather than 24 on the val split: loss 0.18 against 0.22 and 9 against 4 of 19 objects of the
  # right class, in runs before a data fix.)
  stage1_mesh_tokens: 48
  run_dir: runs/demo/stage1
  max_steps: 600
  global_batch_size: 32
  micro_batch_size: 32
