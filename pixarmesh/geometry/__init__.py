"""Layer 1: geometry with numpy only — quantization, boxes, camera frames, sampling, mesh cleaning."""
