"""Evaluation (paper sec. 5): C3DPO's metrics and the evaluation of a model on a split."""
