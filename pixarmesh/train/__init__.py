"""Layer 5: training — optimizer and schedule, checkpoints, distributed set-up, the training loop."""
