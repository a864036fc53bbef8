"""Layer 1: geometry — quantization, boxes, camera frames, sampling, mesh cleaning (numpy), point-to-mesh distances (open3d)."""
