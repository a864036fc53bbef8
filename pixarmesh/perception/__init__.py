"""Real-image front end: Depth Pro depth and intrinsics, Grounded-SAM instances, gravity from the floor.

- `models`: load the three models from local folders or hub ids (a missing one fails at once);
- `depth`: metric depth + focal length (Depth Pro); `instances`: GroundingDINO + SAM; `nms`: the NMS rules;
- `gravity`: pitch / roll from the floor plane (RANSAC), statistical outlier removal;
- `frontend`: one photo -> `PerceivedImage` (the per-image inputs the reader / dataset understand);
- `writer`: the predicted-input formats of `data.schema` (and a one-photo dataset root); `runner`:
  `pixarmesh perceive` over a folder;
- `export`: the outputs of `pixarmesh reconstruct`; `reconstruct`: photo -> perception -> `pixarmesh.infer`.

Heavy imports (torch, transformers, open3d) happen inside the functions that need them.
"""
