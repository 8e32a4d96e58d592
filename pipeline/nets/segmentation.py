"""Segmentation decoder T_S: backbone pyramid to per-pixel plane logits (paper, supp. Fig. 2).

Input: the backbone maps ``[f4, f8, f16]`` (strides 4, 8, 16). Output: logits
``(B, S, 4 * H4, 4 * W4)`` (full image resolution), ``S = num_seg_classes = P + 1`` with class 0
the background and 1..P the global planes.

Layout: a residual block on ``f16``; then two iterations of "bilinear x2 upsampling, add the skip
from the next shallower level (each skip through its own residual block), residual block", which
ends at stride 4; a 1 x 1 classifier and bilinear x4 upsampling. A residual block is
``relu(conv(relu(conv(x))) + shortcut(x))`` with 3 x 3 CoordConvs (plain convs with
``coordconv=False``) and a 1 x 1 conv shortcut when the channel count changes (no normalisation,
as in the paper's figure).

Dropout (probability ``p_D``, element-wise, :mod:`pipeline.nets.dropout`) follows every
residual block. It is active in training
mode and, for Monte Carlo dropout, also in eval mode after ``set_mc_dropout(True)``; the rest of the
network is unaffected. Dropout masks are drawn independently for every batch element, so N_D
Monte Carlo passes can run as one call on features repeated N_D times along the batch dimension.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from pipeline.nets.coordconv import CoordConv2d
from pipeline.nets.dropout import dropout


class ResidualBlock(nn.Module):
    """Two 3 x 3 (Coord)Convs with ReLU and an identity / 1 x 1 shortcut.

    Args:
        in_channels, out_channels: channel counts.
        coordconv: use CoordConv (True) or plain convolutions (False).
    """

    def __init__(self, in_channels: int, out_channels: int, coordconv: bool = True):
        super().__init__()
        self.conv1 = CoordConv2d(in_channels, out_channels, 3, with_coords=coordconv)
        self.conv2 = CoordConv2d(out_channels, out_channels, 3, with_coords=coordconv)
        same = in_channels == out_channels
        self.shortcut = nn.Identity() if same else nn.Conv2d(in_channels, out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        """Args: x ``(B, C_in, H, W)``. Returns ``(B, C_out, H, W)``."""
        return F.relu(self.conv2(F.relu(self.conv1(x))) + self.shortcut(x))


class SegmentationDecoder(nn.Module):
    """T_S.

    Args:
        in_channels: channels of the backbone maps ``[c4, c8, c16]``.
        num_classes: ``S``, background plus planes.
        channels: width of the decoder.
        dropout: ``p_D``.
        coordconv: CoordConv (True) or plain convolutions (False) in every residual block.
    """

    def __init__(
        self,
        in_channels: list[int],
        num_classes: int,
        channels: int = 64,
        dropout: float = 0.1,
        coordconv: bool = True,
    ):
        super().__init__()
        if len(in_channels) != 3:
            raise ValueError(f"expected the channels of 3 backbone maps, got {in_channels}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"segmentation dropout must be in [0, 1), got {dropout}")
        c4, c8, c16 = in_channels
        self.dropout = dropout
        self.mc_dropout = False
        self.input_block = ResidualBlock(c16, channels, coordconv)
        self.skip_blocks = nn.ModuleList(
            [ResidualBlock(c8, channels, coordconv), ResidualBlock(c4, channels, coordconv)]
        )
        self.merge_blocks = nn.ModuleList(
            [ResidualBlock(channels, channels, coordconv) for _ in range(2)]
        )
        self.classifier = nn.Conv2d(channels, num_classes, 1)

    def set_mc_dropout(self, enabled: bool) -> None:
        """Keep dropout active in eval mode (Monte Carlo dropout) or return to the usual rule."""
        self.mc_dropout = bool(enabled)

    def _drop(self, x: Tensor, copies: int = 1) -> Tensor:
        return dropout(x, self.dropout, self.training or self.mc_dropout, copies)

    def forward(self, features: list[Tensor], upsample: bool = True) -> Tensor:
        """Args: features ``[f4 (B, c4, H/4, W/4), f8, f16]``; ``upsample=False`` returns the
        logits at the decoder's native stride 4.

        Returns:
            logits ``(B, S, H, W)`` with ``H = 4 * H/4`` (or ``(B, S, H/4, W/4)``).
        """
        f4, f8, f16 = features
        return self._decode(
            self.input_block(f16), [self.skip_blocks[0](f8), self.skip_blocks[1](f4)], upsample
        )

    def forward_mc(self, features: list[Tensor], n_samples: int, upsample: bool = True) -> Tensor:
        """``n_samples`` stochastic passes in one batched call (Monte Carlo dropout).

        The blocks in front of a dropout (the input block on ``f16`` and the skip blocks) are
        deterministic, so they run once per image; the first dropout on each of their outputs
        repeats it ``n_samples`` times along the batch (without a separate copy) and everything
        from there on runs per pass, each with its own masks. Equal in distribution to
        ``n_samples`` calls of :meth:`forward`.

        Returns:
            logits ``(n_samples, B, S, H, W)`` (native stride 4 with ``upsample=False``).
        """
        f4, f8, f16 = features
        b = f16.shape[0]
        # channels-last: about 10 % faster convolutions and upsampling on the N_D copies
        x = self.input_block(f16).contiguous(memory_format=torch.channels_last)
        skips = [
            block(f).contiguous(memory_format=torch.channels_last)
            for block, f in zip(self.skip_blocks, (f8, f4), strict=True)
        ]
        logits = self._decode(x, skips, upsample, copies=n_samples)
        return logits.view(n_samples, b, *logits.shape[1:])

    def _decode(self, x: Tensor, skips: list[Tensor], upsample: bool, copies: int = 1) -> Tensor:
        # the first dropout on each input repeats it ``copies`` times (Monte Carlo passes)
        x = self._drop(x, copies)  # (copies * B, C, H/16, W/16)
        for skip, merge_block in zip(skips, self.merge_blocks, strict=True):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = x + self._drop(skip, copies)
            x = self._drop(merge_block(x))  # (., C, H/8, W/8) then (., C, H/4, W/4)
        logits = self.classifier(x)  # (B, S, H/4, W/4)
        if not upsample:
            return logits
        # channels-last (classes innermost in memory): the bilinear kernel and a per-pixel
        # softmax over the classes (the loss) both run about twice as fast on this layout
        logits = logits.contiguous(memory_format=torch.channels_last)
        return F.interpolate(logits, scale_factor=4, mode="bilinear", align_corners=False)
