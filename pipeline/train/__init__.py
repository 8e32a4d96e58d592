"""Training (paper sec. 4.3): the loop, the losses, the batch sampler, checkpoints, and one
recursion's resumable run (:func:`pipeline.train.run.train_recursion`)."""
