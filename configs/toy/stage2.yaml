# Demo stage 2: full pose + mesh sequence, initialized from the demo's stage-1 weights. The ~25 pose
# targets drown among ~550 mesh targets, and stage 2 loses much of the stage-1 boxes: counting each
# pose target 5 times, a stage-1 test box IoU of 0.20 fell to 0.10; at 20 times the demo's 0.26 falls
# to 0.14.
base: demo.yaml
train:
  stage: 2
  run_dir: runs/demo/stage2
  init_from: runs/demo/stage1/checkpoints/last
  max_steps: 400
  lr: 2e-3
  min_lr: 2e-4
  warmup_steps: 10
  pose_loss_weight: 20
  # Stage 2 also forgets which mesh an object is: free decoding starts the right class's mesh for 28 of
  # 39 test objects after stage 1 and 14 after stage 2. Counting the first 8 mesh targets (the start
  # that names the model; no two toy models share it) 20 times keeps much of it: 26 of 39 with this
  # config. Chosen on the val split (val loss / val objects of 21 starting as the right class): none
  # 0.23 / 10, this config 0.22 / 14; scratch runs from the demo's stage 1 that weighted the head
  # inside the mesh mean: K 8 w 20 0.23 / 16, K 16 w 20 0.25 / 15, K 8 w 50 0.30 / 11; a frozen
  # encoder instead 0.22 / 12; lr 1e-3 instead 0.37 / 17.
  mesh_head_tokens: 8
  mesh_head_weight: 20
