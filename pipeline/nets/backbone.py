"""Backbones T_B: images to a pyramid of feature maps at strides 4, 8 and 16 (timm style).

A backbone is only a feature extractor: ``forward(images (B, 3, H, W)) -> [f4, f8, f16]`` with
``f_s`` of shape ``(B, channels[i], H / s, W / s)``; heads attach to these maps. Images given to a
backbone are already normalised (``PPHNet`` applies the ImageNet mean / std to [0, 1] RGB input).

* ``"compact"``: a small conv-BN-ReLU CNN for CPU training (64 x 64 input gives 16 x 16, 8 x 8 and
  4 x 4 maps with 32, 64 and 128 channels).
* ``"resnet18"`` / ``"resnet50"``: torchvision ResNets truncated after ``layer3`` (``layer1..3``
  give strides 4 / 8 / 16). torchvision is an optional extra (``pip install '.[vision]'``) and is
  imported only when such a backbone is requested. ImageNet weights are read from a local file
  (``torch.load(path, weights_only=True)``, a torchvision ``state_dict``); nothing is downloaded.

Freezing sets ``requires_grad = False`` on every parameter and keeps every BatchNorm in eval mode,
whatever ``train()`` is called with.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

BACKBONES = ("compact", "resnet18", "resnet50")
STRIDES = (4, 8, 16)


def _conv_bn_relu(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class Backbone(nn.Module):
    """A list of stages; stage ``i`` outputs the map at stride ``STRIDES[i]``.

    Attributes:
        channels: channel count of each returned map, ``[c4, c8, c16]``.
        strides: ``[4, 8, 16]``.
        frozen: whether parameters are frozen and BatchNorm fixed in eval mode.
    """

    def __init__(self, stages: list[nn.Module], channels: list[int], frozen: bool = False):
        super().__init__()
        if len(stages) != len(STRIDES) or len(channels) != len(STRIDES):
            raise ValueError(f"a backbone needs {len(STRIDES)} stages, got {len(stages)}")
        self.stages = nn.ModuleList(stages)
        self.channels = list(channels)
        self.strides = list(STRIDES)
        self.frozen = False
        if frozen:
            self.freeze()

    def freeze(self) -> None:
        """Stop gradients into the backbone and fix its BatchNorm statistics."""
        self.frozen = True
        for p in self.parameters():
            p.requires_grad_(False)
        self.train(self.training)

    def train(self, mode: bool = True) -> Backbone:
        super().train(mode)
        if self.frozen:
            for m in self.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()
        return self

    def forward(self, images: Tensor) -> list[Tensor]:
        """Args: images ``(B, 3, H, W)``, normalised. Returns ``[f4, f8, f16]``."""
        features = []
        x = images
        for stage in self.stages:
            x = stage(x)
            features.append(x)
        return features


def _compact() -> Backbone:
    stages = [
        nn.Sequential(_conv_bn_relu(3, 24, 2), _conv_bn_relu(24, 32, 2), _conv_bn_relu(32, 32)),
        nn.Sequential(_conv_bn_relu(32, 64, 2), _conv_bn_relu(64, 64)),
        nn.Sequential(_conv_bn_relu(64, 128, 2), _conv_bn_relu(128, 128)),
    ]
    return Backbone(stages, [32, 64, 128])


def _resnet(name: str, weights_path: str | Path | None) -> Backbone:
    if weights_path is not None and not Path(weights_path).is_file():
        raise FileNotFoundError(
            f"backbone {name!r}: ImageNet weights file {str(weights_path)!r} does not exist "
            "(weights are never downloaded; put a torchvision state_dict there or set "
            "backbone_weights to null for random initialisation)"
        )
    try:
        import torchvision
    except ImportError as err:
        raise ImportError(
            f"backbone {name!r} needs torchvision, which is not installed; install the optional "
            "extra (pip install '.[vision]') or use backbone 'compact'"
        ) from err
    net = getattr(torchvision.models, name)(weights=None)
    if weights_path is not None:
        state = torch.load(weights_path, map_location="cpu", weights_only=True)
        if isinstance(state, dict) and "state_dict" in state:
            state = state["state_dict"]
        try:
            net.load_state_dict(state, strict=True)
        except RuntimeError as err:
            raise RuntimeError(
                f"backbone {name!r}: {str(weights_path)!r} is not a torchvision {name} "
                f"state_dict: {err}"
            ) from err
    stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool, net.layer1)
    channels = {"resnet18": [64, 128, 256], "resnet50": [256, 512, 1024]}[name]
    return Backbone([stem, net.layer2, net.layer3], channels)


def build_backbone(
    name: str, weights_path: str | Path | None = None, freeze: bool = False
) -> Backbone:
    """Build a backbone by name.

    Args:
        name: one of ``"compact"``, ``"resnet18"``, ``"resnet50"``.
        weights_path: local torchvision ImageNet ``state_dict`` for the ResNets (None: random
            initialisation). Must be None for ``"compact"``.
        freeze: freeze parameters and BatchNorm statistics.

    Returns:
        a :class:`Backbone` whose forward returns maps at strides 4, 8, 16.
    """
    if name == "compact":
        if weights_path is not None:
            raise ValueError("backbone 'compact' has no pretrained weights; set weights to null")
        backbone = _compact()
    elif name in ("resnet18", "resnet50"):
        backbone = _resnet(name, weights_path)
    else:
        raise ValueError(f"unknown backbone {name!r}; expected one of {BACKBONES}")
    if freeze:
        backbone.freeze()
    return backbone
