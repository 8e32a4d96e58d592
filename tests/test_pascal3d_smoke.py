"""The real-data path as docs/pascal3d.md documents it, end to end on a generated fixture.

A copy of this working tree (a fresh git repository) gets a C3DPO-format fixture of all 12
PASCAL3D+ classes at the profile's default paths (``data/pascal3d/...``); then the documented
commands run as DVC experiments: ``make repro PROFILE=pascal3d``'s ``dvc exp run -S <profile>``
(224 px, ResNet-50, frozen) and the fine-tuned variant (``-S model.freeze_backbone=false``),
both from random weights (``model.backbone_weights=null``, as the docs say for a machine
without the ImageNet file), with a couple of training steps and one recursion; and the 100 %
command (``dvc exp run evaluate_r0 ... -S data.labeled_fraction=1.0``). ``train.device=auto``
takes CUDA where there is one.
"""

from __future__ import annotations

import json
import sys

import fixtures_pascal3d as F
import pytest
import torch
from test_dvc_pipeline import dvc, sh, snapshot

from pipeline.hulls import load_hulls
from pipeline.nets.backbone import build_backbone
from pph.tools.profile import command_for, hydra_value

pytestmark = pytest.mark.slow

SMOKE = {  # a couple of steps of everything, one recursion
    "model.backbone_weights": None,
    "train.epochs": 1,
    "train.recursion_epochs": 1,
    "train.steps_per_epoch": 2,
    "train.batch_size": 8,
    "infer.n_dropout": 2,
    "search.n_candidates": 4,
    "report.gallery_samples": 2,
}
ONE_RECURSION = ("-S", "~recursions.r2", "-S", "~recursions.r3")  # Hydra deletions


def _exp_run(repo, *extra: str, targets: tuple[str, ...] = ()) -> None:
    # an experiment leaves its params in the workspace: start each from the committed ones
    # (the documented `git checkout params.yaml`)
    sh("git", "checkout", "--", "params.yaml", cwd=repo)
    cmd = command_for("pascal3d")  # what `make repro PROFILE=pascal3d` runs, in the repo
    assert cmd[:3] == ["dvc", "exp", "run"]
    args = [*cmd[3:], *(a for k, v in SMOKE.items() for a in ("-S", f"{k}={hydra_value(v)}"))]
    dvc("exp", "run", *targets, *args, *extra, cwd=repo, timeout=1500)


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    dst = snapshot(tmp_path_factory.mktemp("smoke") / "repo")
    F.generated_dataset(dst / "data/pascal3d", load_hulls("pascal3d"), n_train=48, n_val=24)
    return dst


def _backbone(path) -> dict[str, torch.Tensor]:
    state = torch.load(path, map_location="cpu", weights_only=True)["model"]
    return {k: v for k, v in state.items() if k.startswith("backbone.")}


def test_frozen_resnet50_whole_dag(repo):
    _exp_run(repo, *ONE_RECURSION)
    metrics = json.loads((repo / "reports/r1/per_category.json").read_text())
    assert len(metrics["test"]["mpjpe"]["per_category"]) == 12
    assert (repo / "reports/summary.md").is_file() and (repo / "reports/galleries/r1.png").is_file()
    r0, r1 = _backbone(repo / "models/r0/model.pt"), _backbone(repo / "models/r1/model.pt")
    assert len(r0) == len(build_backbone("resnet50").state_dict())  # ResNet-50 up to layer3
    assert all(torch.equal(r0[k], r1[k]) for k in r0)  # frozen: weights and BN statistics
    means = [v for k, v in r0.items() if k.endswith("running_mean")]
    assert means and all(not v.any() for v in means)  # never updated from their initial zeros
    exps = dvc("exp", "show", "--json", cwd=repo).stdout
    assert "freeze_backbone" in exps


def test_fine_tuned_resnet50_whole_dag(repo):
    _exp_run(repo, *ONE_RECURSION, "-S", "model.freeze_backbone=false")
    r0, r1 = _backbone(repo / "models/r0/model.pt"), _backbone(repo / "models/r1/model.pt")
    moved = [k for k in r0 if k.endswith("running_mean") and r0[k].any()]
    assert moved  # BatchNorm statistics were updated in training
    assert any(not torch.equal(r0[k], r1[k]) for k in r0)  # and the weights trained
    detail = json.loads((repo / "reports/r1/per_category.json").read_text())
    assert detail["test"]["n_samples"] == 24


def test_the_documented_100_percent_command(repo):
    _exp_run(repo, "-S", "model.freeze_backbone=false", "-S", "data.labeled_fraction=1.0",
             targets=("evaluate_r0",))
    metrics = json.loads((repo / "reports/r0/per_category.json").read_text())
    assert metrics["test"]["n_samples"] == 24
    show = json.loads(dvc("exp", "show", "--json", cwd=repo).stdout)
    assert "labeled_fraction" in json.dumps(show)  # the experiment was saved
    res = sh(sys.executable, "-m", "dvc", "exp", "show", "--csv", cwd=repo)
    assert res.stdout.count("\n") >= 4  # header, workspace, baseline and the experiments
