"""The ResNet backbones: torchvision's state_dict layout, strict loading, freezing.

``fixtures/torchvision_resnet_keys.json`` lists ``(name, shape, dtype)`` of every entry of
``torchvision.models.resnet18/50(weights=None).state_dict()``, written by torchvision 0.28 itself
(its ``source`` field), so the layout is checked against torchvision, not against our own code.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from torch import nn

from pipeline.errors import UserError
from pipeline.nets.backbone import build_backbone
from pipeline.nets.resnet import ResNet

KEYS = json.loads((Path(__file__).parent / "fixtures" / "torchvision_resnet_keys.json").read_text())


def _torchvision_layout(name: str, seed: int = 0) -> dict[str, torch.Tensor]:
    """A random state_dict with torchvision's keys, shapes and dtypes (as an ImageNet file)."""
    g = torch.Generator().manual_seed(seed)
    out = {}
    for key, shape, dtype in KEYS[name]:
        if dtype == "int64":
            out[key] = torch.tensor(7, dtype=torch.int64)
        elif key.endswith("running_var"):
            out[key] = torch.rand(shape, generator=g) + 0.5
        else:
            out[key] = torch.randn(shape, generator=g)
    return out


@pytest.mark.parametrize("name", ["resnet18", "resnet50"])
def test_names_shapes_and_order_are_torchvisions(name):
    ours = ResNet(name).state_dict()
    layout = [[k, list(v.shape), str(v.dtype).removeprefix("torch.")] for k, v in ours.items()]
    assert layout == KEYS[name]


@pytest.mark.parametrize("name", ["resnet18", "resnet50"])
def test_a_torchvision_state_dict_loads_strictly(tmp_path, name):
    state = _torchvision_layout(name)
    path = tmp_path / f"{name}.pth"
    torch.save(state, path)
    backbone = build_backbone(name, path)
    loaded = dict(backbone.named_parameters()) | dict(backbone.named_buffers())
    # the backbone keeps the stem, layer1..3 under stages.0..2: every kept tensor is the file's
    stage_of = {"stages.0.0": "conv1", "stages.0.1": "bn1", "stages.0.4": "layer1",
                "stages.1": "layer2", "stages.2": "layer3"}
    checked = 0
    for key, value in loaded.items():
        prefix = next(p for p in stage_of if key.startswith(p + "."))
        source = stage_of[prefix] + key[len(prefix):]
        assert torch.equal(value, state[source]), key
        checked += 1
    assert checked == sum(1 for k in state if not k.startswith(("layer4.", "fc.")))


def test_feature_maps_at_224_px():
    backbone = build_backbone("resnet50").eval()
    with torch.no_grad():
        maps = backbone(torch.zeros(1, 3, 224, 224))
    assert [tuple(m.shape[1:]) for m in maps] == [(256, 56, 56), (512, 28, 28), (1024, 14, 14)]
    assert backbone.channels == [256, 512, 1024]
    assert build_backbone("resnet18").channels == [64, 128, 256]


def test_missing_wrong_and_misshapen_files_are_one_line_errors(tmp_path):
    with pytest.raises(UserError, match=r"does not exist; expected torchvision's ImageNet "
                                        r"resnet50 state_dict there \(download https://"):
        build_backbone("resnet50", tmp_path / "none.pth")
    torch.save(_torchvision_layout("resnet18"), tmp_path / "r18.pth")
    with pytest.raises(UserError, match=r"not a torchvision resnet50 state_dict: .* keys missing"):
        build_backbone("resnet50", tmp_path / "r18.pth")
    bad = _torchvision_layout("resnet18")
    bad["layer2.0.conv1.weight"] = torch.zeros(3, 3)
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(UserError, match=r"layer2.0.conv1.weight: expected shape \(128, 64, 3, 3\)"):
        build_backbone("resnet18", tmp_path / "bad.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a torch file")
    with pytest.raises(UserError, match="not a torch state_dict file"):
        build_backbone("resnet18", tmp_path / "junk.pth")
    with pytest.raises(UserError) as err:
        build_backbone("resnet18", tmp_path / "none.pth")
    assert "\n" not in str(err.value)


def _train_steps(backbone: nn.Module, steps: int = 3) -> None:
    head = nn.Conv2d(backbone.channels[-1], 1, 1)
    model = nn.ModuleDict({"backbone": backbone, "head": head})
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-2)
    g = torch.Generator().manual_seed(0)
    model.train()
    for _ in range(steps):
        x = torch.randn(4, 3, 64, 64, generator=g)
        loss = head(backbone(x)[-1]).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


@pytest.mark.parametrize("name", ["resnet18", "resnet50"])
def test_a_frozen_backbone_changes_neither_weights_nor_batchnorm_statistics(tmp_path, name):
    torch.save(_torchvision_layout(name), tmp_path / "w.pth")
    frozen = build_backbone(name, tmp_path / "w.pth", freeze=True)
    before = {k: v.clone() for k, v in frozen.state_dict().items()}
    _train_steps(frozen)
    after = frozen.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    assert all(not p.requires_grad for p in frozen.parameters())
    bns = [m for m in frozen.modules() if isinstance(m, nn.BatchNorm2d)]
    assert bns and all(not m.training for m in bns)  # eval mode after model.train()

    free = build_backbone(name, tmp_path / "w.pth", freeze=False)
    _train_steps(free)  # the same steps do move an unfrozen backbone (the check is not vacuous)
    moved = free.state_dict()
    assert not torch.equal(before["stages.0.1.running_mean"], moved["stages.0.1.running_mean"])
    assert not torch.equal(before["stages.2.0.conv1.weight"], moved["stages.2.0.conv1.weight"])
