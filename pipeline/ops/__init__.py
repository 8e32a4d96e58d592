"""Numeric kernels shared by the data, the model and the pseudo-labels: rendering, rotations,
coordinates."""
