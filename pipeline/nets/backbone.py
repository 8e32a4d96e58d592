"""Backbones T_B: images to a pyramid of feature maps at strides 4, 8 and 16 (timm style).

A backbone is only a feature extractor: ``forward(images (B, 3, H, W)) -> [f4, f8, f16]`` with
``f_s`` of shape ``(B, channels[i], H / s, W / s)``; heads attach to these maps. Images given to a
backbone are already normalised (``PPHNet`` applies the ImageNet mean / std to [0, 1] RGB input).

* ``"compact"``: a small conv-BN-ReLU CNN for CPU training (64 x 64 input gives 16 x 16, 8 x 8 and
  4 x 4 maps with 32, 64 and 128 channels).
* ``"resnet18"`` / ``"resnet50"``: :class:`pipeline.nets.resnet.ResNet` (torchvision's layout,
  no torchvision needed) truncated after ``layer3`` (``layer1..3`` give strides 4 / 8 / 16).
  ImageNet weights are read from a local torchvision ``state_dict`` file
  (``torch.load(path, weights_only=True)``) and loaded strictly; nothing is downloaded.

Freezing sets ``requires_grad = False`` on every parameter and keeps every BatchNorm in eval mode,
whatever ``train()`` is called with.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from pipeline.args.model import BACKBONES
from pipeline.errors import UserError
from pipeline.nets.resnet import ResNet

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


WEIGHT_URLS = {  # torchvision's IMAGENET1K_V1 files (state_dicts in the layout of ResNet)
    "resnet18": "https://download.pytorch.org/models/resnet18-f37072fd.pth",
    "resnet50": "https://download.pytorch.org/models/resnet50-0676ba61.pth",
}


def _resnet(name: str, weights_path: str | Path | None) -> Backbone:
    net = ResNet(name)
    if weights_path is not None:
        net.load_state_dict(load_resnet_weights(name, weights_path, net.state_dict()), strict=True)
    stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool, net.layer1)
    return Backbone([stem, net.layer2, net.layer3], net.stage_channels[:3])


def load_resnet_weights(
    name: str, path: str | Path, expected: dict[str, Tensor]
) -> dict[str, Tensor]:
    """The ImageNet ``state_dict`` at ``path`` for ResNet ``name``, checked key by key and shape by
    shape against ``expected`` (the :class:`ResNet`'s own ``state_dict``, torchvision's layout);
    errors are one line naming the file."""
    path = Path(path)
    if not path.is_file():
        raise UserError(
            f"model.backbone_weights: {path} does not exist; expected torchvision's ImageNet "
            f"{name} state_dict there (download {WEIGHT_URLS[name]} to that path, "
            "docs/pascal3d.md), or set model.backbone_weights=null to train from scratch"
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated, pickled-object or non-torch file
        raise UserError(f"{path}: not a torch state_dict file ({type(exc).__name__})") from None
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise UserError(f"{path}: expected a state_dict (a mapping of tensors), got {type(state)}")
    missing = [k for k in expected if k not in state]
    extra = [k for k in state if k not in expected]
    if missing or extra:
        raise UserError(
            f"{path}: not a torchvision {name} state_dict: "
            + (f"{len(missing)} keys missing (first {missing[0]})" if missing else "")
            + ("; " if missing and extra else "")
            + (f"{len(extra)} unexpected keys (first {extra[0]})" if extra else "")
        )
    for key, ref in expected.items():
        value = state[key]
        if not isinstance(value, Tensor) or tuple(value.shape) != tuple(ref.shape):
            shape = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
            raise UserError(
                f"{path}: {key}: expected shape {tuple(ref.shape)} of torchvision {name}, "
                f"got {shape}"
            )
    return state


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
