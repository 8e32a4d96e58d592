"""The cost model (benchmarks/cost.py): its FLOP count, its fits and its projection."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from benchmarks import cost, rehearsal
from benchmarks.gpu_check import quick_settings  # the same stages at 64 px, a compact backbone
from benchmarks.settings import ROOT
from pipeline.nets import build_model
from pph.config import load_config
from tests.test_engine import MODEL_ARGS


def test_fit_two_is_the_line_through_both_points():
    fit = cost.fit_two((10, 30), (7.0, 13.0))
    assert fit.slope == pytest.approx(0.3) and fit.intercept == pytest.approx(4.0)
    assert fit.at(19_134) == pytest.approx(4.0 + 0.3 * 19_134)
    with pytest.raises(ValueError, match="must differ"):
        cost.fit_two((5, 5), (1.0, 2.0))


def test_counted_flops_of_a_linear_layer_are_its_multiply_adds():
    layer = torch.nn.Linear(8, 4, bias=False)
    x = torch.randn(3, 8)
    assert cost.counted_flops(lambda: layer(x)) == 2 * 3 * 8 * 4
    # forward and backward: the weight's gradient, then the input's too, a matmul each
    assert cost.counted_flops(lambda: layer(x).sum().backward()) == 2 * 2 * 3 * 8 * 4
    x.requires_grad_(True)
    assert cost.counted_flops(lambda: layer(x).sum().backward()) == 3 * 2 * 3 * 8 * 4


def test_counted_flops_of_the_model_match_the_counter_on_the_same_model():
    torch.manual_seed(0)
    net = build_model(MODEL_ARGS).eval().requires_grad_(False)
    images = torch.rand(2, 3, MODEL_ARGS.image_size, MODEL_ARGS.image_size)
    mask = torch.ones(2, MODEL_ARGS.num_keypoints, dtype=torch.bool)
    with torch.no_grad():
        # torch's own counter, with its module tracker (which needs parameters without grad
        # here: its hooks fail on the decoder's expanded queries under autograd)
        counter = FlopCounterMode(display=False)
        with counter:
            net(images, mask)
        ours = cost.counted_flops(lambda: net(images, mask))
    assert ours == counter.get_total_flops() > 0


def test_mc_flops_grow_linearly_with_the_dropout_passes():
    torch.manual_seed(0)
    net = build_model(MODEL_ARGS).eval()
    images = torch.rand(2, 3, MODEL_ARGS.image_size, MODEL_ARGS.image_size)
    with torch.no_grad():
        feats = net.forward_features(images)
        flops = [cost.counted_flops(lambda n=n: net.segment_mc(feats, n)) for n in (2, 4, 6)]
    assert flops[1] - flops[0] == flops[2] - flops[1] > 0


def test_peak_tensor_bytes_sees_what_is_live_at_once():
    def together() -> None:
        a = torch.empty(1024)
        b = torch.empty(1024)
        del a, b

    def one_at_a_time() -> None:
        for _ in range(3):
            a = torch.empty(1024)
            del a

    assert cost.peak_tensor_bytes(together) == 2 * 4096
    assert cost.peak_tensor_bytes(one_at_a_time) == 4096


def test_torch_op_share_tells_operator_time_from_host_time():
    # wide margins: a ratio of two times of one call, on a machine that may be busy
    a = torch.randn(768, 768)

    def operators() -> None:
        for _ in range(8):
            a @ a

    def host() -> None:
        time.sleep(0.2)
        a + 1

    assert cost.torch_op_share(operators) > 0.6
    assert cost.torch_op_share(host) < 0.1


def _measured(tmp_path, seconds: dict[str, tuple[float, float]]) -> dict:
    """A :func:`cost.measure` result with the given stage times at two sizes."""
    cfg = load_config(rehearsal.write_params(tmp_path, "pascal3d", {}))
    counts = ({"train": 48, "test": 12, "unlabeled": 43}, {"train": 144, "test": 36,
                                                           "unlabeled": 129})
    runs = [{"n_train": c["train"], "n_val": c["test"], "steps": steps, "counts": c,
             "stages": {s: {"run_s": seconds[s][i], "import_s": 1.0,
                            "peak_rss_bytes": (i + 1) * 2**30} for s in rehearsal.STAGES}}
            for i, (c, steps) in enumerate(zip(counts, (2, 6), strict=True))]
    probe = {"flops_per_item": 1e10, "op_share": 0.75, "device_bytes": 2**30,
             "batch": 32}
    return {"profile": "pascal3d", "runs": runs, "config": cfg,
            "probes": {k: dict(probe) for k in ("train", "infer", "evaluate")}}


def test_projection_of_each_stage_and_of_the_recursion(tmp_path):
    seconds = {s: (10.0, 20.0) for s in rehearsal.STAGES}
    node = cost.Node()
    record = cost.project(_measured(tmp_path, seconds), node, here_cores=2)
    full, stages = record["full_size"], record["stages"]
    assert full["train"] == 19_134 and full["test"] == 1_950
    assert full["labeled"] + full["unlabeled"] == 19_134
    # search: 43 -> 129 unlabeled samples took 10 -> 20 s; 16 shards against 2 cores here
    slope = 10.0 / (129 - 43)
    search = stages["search"]
    assert search["seconds_per_item_here"] == pytest.approx(slope)
    assert search["items"] == full["unlabeled"]
    fixed = 10.0 - slope * 43
    assert search["projected_seconds"] == pytest.approx(
        fixed + slope * full["unlabeled"] * 2 / node.cores)
    # a network stage: its FLOPs at the sustained share of the GPU's fp32 peak, plus the host
    # work measured here (its time per item less its network's)
    train = stages["train"]
    views = full["train_views"]
    slope = 10.0 / ((6 - 2) * 32)
    gpu = 1e10 * views / (node.fp32_tflops * 1e12 * node.sustained_share)
    host = slope * (1 - 0.75) * views  # the quarter of the step outside torch operators
    assert train["gpu_seconds"] == pytest.approx(gpu)
    assert train["projected_seconds"] == pytest.approx(
        max(0.0, 10.0 - slope * 2 * 32) + gpu + host)
    # 60 passes over every training entry at batch 32, the profile's budget
    assert views == 60 * -(-19_134 // 32) * 32
    total = sum(stages[s]["projected_seconds"] for s in rehearsal.RECURSION)
    assert record["projected_recursion_hours"] == pytest.approx(total / 3600)
    assert record["dominant_stage"] == max(
        rehearsal.RECURSION, key=lambda s: stages[s]["projected_seconds"])
    assert record["goal_met"] == (total / 3600 <= cost.GOAL_HOURS)
    assert any("16 cores" in line for line in record["assumptions"])
    # host memory grows with the samples each stage loads: 1 GiB -> 2 GiB here
    assert stages["infer"]["host_bytes_per_sample"] == pytest.approx(2**30 / (129 - 43))


def test_train_projection_uses_bf16_under_amp(tmp_path):
    seconds = {s: (10.0, 20.0) for s in rehearsal.STAGES}
    measured = _measured(tmp_path, seconds)
    plain = cost.project(measured)["stages"]["train"]
    config = measured["config"]
    measured["config"] = config.model_copy(
        update={"train": config.train.model_copy(update={"amp": True})})
    amp = cost.project(measured)["stages"]["train"]
    assert amp["gpu_seconds"] == pytest.approx(
        plain["gpu_seconds"] * cost.Node().fp32_tflops / cost.Node().bf16_tflops)
    assert "bf16" in amp["where"] and "fp32" in plain["where"]


@pytest.mark.slow
def test_the_cost_command_end_to_end_at_a_tiny_size(tmp_path, capsys):
    out = tmp_path / "cost.json"
    record = cost.run("pascal3d", out, sizes=((24, 6, 1), (48, 12, 2)),
                      extra=quick_settings()["extra"], log=lambda _line: None)
    cost.show(record)
    printed = capsys.readouterr().out
    written = json.loads(out.read_text())
    assert set(written["stages"]) == set(rehearsal.STAGES)
    for stage, row in written["stages"].items():
        assert row["projected_seconds"] >= 0, stage
        assert row["measured_items"][0] < row["measured_items"][1], stage
        assert (row["flops_per_item"] is None) == (cost.probe_for(stage) is None), stage
    assert written["projected_recursion_hours"] == pytest.approx(
        sum(written["stages"][s]["projected_seconds"] for s in rehearsal.RECURSION) / 3600)
    assert written["dominant_stage"] in rehearsal.RECURSION
    assert f"the dominant stage: {written['dominant_stage']}" in printed
    for stage in rehearsal.STAGES:
        assert stage in printed
    # the measurements kept in the record project to the same figures again
    again = cost.reproject(out)
    assert again["stages"] == written["stages"] and again["runs"] == written["runs"]
    assert json.loads(out.read_text()) == json.loads(json.dumps(again))
    assert cost.BLOCK_START in cost.with_table(f"a\n{cost.BLOCK_START}\nold\n{cost.BLOCK_END}\n",
                                               written)


def test_the_cost_command_names_an_unknown_profile_in_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pph", "benchmark", "cost", "--profile", "nope",
                          "--out", str(tmp_path / "c.json")], cwd=ROOT, capture_output=True,
                         text=True)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "no such profile" in res.stderr
    assert not (tmp_path / "c.json").exists()


def test_the_docs_quote_the_committed_cost_figures():
    """docs/pascal3d.md's table is reports/bench/cost.json as `python -m benchmarks.cost --docs`
    renders it: a figure in the prose is the measured one."""
    record = json.loads((ROOT / "reports/bench/cost.json").read_text())
    text = cost.DOCS.read_text()
    assert cost.with_table(text, record) == text, (
        "docs/pascal3d.md's cost table differs from reports/bench/cost.json: run "
        "`python -m benchmarks.cost --docs`")
    assert record["profile"] == "pascal3d" and record["full_size"]["train"] == 19_134
