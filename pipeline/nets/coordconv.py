"""CoordConv (Liu et al., 2018): a convolution that also sees where it is in the image.

Two channels holding the pixel-centre coordinates, normalised to [-1, 1] (x from left to right,
y from top to bottom), are concatenated to the input before the convolution. With
``with_coords=False`` the module is a plain convolution (for the ablation).

The convolution is linear, so the coordinate channels' share of it is the same map for every
image of a batch: :class:`CoordConv2d` convolves the features with the weight's feature slice
and adds the coordinate slice's response, computed once per call on one image, instead of
copying two more channels onto every image (the same function; the sums are grouped in
another order, so the last bits differ from a convolution of the concatenation).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def coordinate_channels(x: Tensor) -> Tensor:
    """Normalised coordinate maps for a feature map.

    Args:
        x: ``(B, C, H, W)`` features (only shape, dtype and device are used).

    Returns:
        ``(B, 2, H, W)``: channel 0 is x in [-1, 1] (constant down columns), channel 1 is y.
    """
    b, _, h, w = x.shape
    ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype, device=x.device)
    xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype, device=x.device)
    grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")  # (H, W) each
    return torch.stack((grid_x, grid_y))[None].expand(b, 2, h, w)


class CoordConv2d(nn.Module):
    """``Conv2d`` over ``[x, coordinate_channels(x)]``; 'same' padding for odd kernels.

    Args:
        in_channels, out_channels, kernel_size: as for ``nn.Conv2d`` (stride 1).
        with_coords: False makes this a plain ``Conv2d(in_channels, out_channels)``.
    """

    def __init__(
        self, in_channels: int, out_channels: int, kernel_size: int = 3, with_coords: bool = True
    ):
        super().__init__()
        self.with_coords = with_coords
        extra = 2 if with_coords else 0
        self.conv = nn.Conv2d(
            in_channels + extra, out_channels, kernel_size, padding=kernel_size // 2
        )

    def forward(self, x: Tensor) -> Tensor:
        """Args: x ``(B, C_in, H, W)``. Returns ``(B, C_out, H, W)``."""
        if not self.with_coords:
            return self.conv(x)
        n_in = x.shape[1]
        weight, pad = self.conv.weight, self.conv.padding
        coords = coordinate_channels(x[:1])  # (1, 2, H, W)
        coord_term = F.conv2d(coords, weight[:, n_in:], self.conv.bias, padding=pad)
        return F.conv2d(x, weight[:, :n_in], None, padding=pad).add_(coord_term)
