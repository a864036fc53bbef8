"""Layer 5: evaluation — metrics, alignment, layout matching, and the paper's protocol and tables."""
