"""Numeric kernels shared by the data, the model and the pseudo-labels: rendering, rotations,
coordinates, crop geometry (:mod:`~pipeline.ops.crop`) and image decoding
(:mod:`~pipeline.ops.image_io`)."""
