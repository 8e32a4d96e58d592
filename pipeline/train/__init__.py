"""Training (paper sec. 4.3): the loop, the losses, the batch sampler, checkpoints."""
