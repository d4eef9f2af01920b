"""Training (paper, section 4): losses, in-memory splits, the loop, checkpoints."""
