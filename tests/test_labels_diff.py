"""`pph labels diff`: the library on hand-made versions with known differences, the command
between two recursions of a workspace, and between two git revisions of a DVC repository."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.data.parquet import read_table, write_table
from pipeline.data.png import encode_png
from pipeline.errors import DataError
from pipeline.hulls import load_hulls
from pipeline.pseudo.diff import LabelsVersion, as_dict, diff_labels, format_table
from pipeline.pseudo.store import read_artifact, write_part
from pph.tools.labels import app

ROOT = Path(__file__).resolve().parents[1]
SIZE = 16
HULLS = load_hulls("synthetic")
CARS, CHAIRS = HULLS.category_names[:2]  # two categories of the built-in set
K = {c: HULLS[c].num_keypoints for c in (CARS, CHAIRS)}


def base_sample(sid: str, cat: str) -> dict:
    """Pseudo-label: class 1 with the top row uncertain; targets: a deterministic grid."""
    lab = np.ones((SIZE, SIZE), np.uint8)
    lab[0] = 255
    seed = sum(map(ord, sid))
    tgt = np.random.default_rng(seed).uniform(0, SIZE, (K[cat], 2)).astype(np.float32)
    return {"sample_id": sid, "category": cat, "label": lab, "targets": tgt, "direction": 1}


def write_version(root: Path, samples: list[dict], schema_version: int = 3) -> LabelsVersion:
    """``root/filtered`` and ``root/targets`` artifacts of ``samples``, read back;
    ``schema_version`` 2: as written before rows carried ``image_digest``."""
    cols_f = {"sample_id": [], "category": [], "pseudo_label_png": [], "search_label_png": [],
              "direction": [],
              "plane_visible": [], "agreement": []}
    cols_t = {"sample_id": [], "category": [], "targets_2d": [], "chosen_plane": [],
              "chosen_candidate": [], "iou": [], "moved": []}
    for s in samples:
        k, n_planes = K[s["category"]], HULLS[s["category"]].num_planes
        for cols in (cols_f, cols_t):
            cols["sample_id"].append(s["sample_id"])
            cols["category"].append(s["category"])
            cols.setdefault("image_digest", []).append(s.get("digest", s["sample_id"]))
        cols_f["pseudo_label_png"].append(encode_png(s["label"]))
        cols_f["search_label_png"].append(encode_png(s["label"]))
        cols_f["direction"].append(s["direction"])
        cols_f["plane_visible"].append([True] * n_planes)
        cols_f["agreement"].append([0.5, 0.25])
        cols_t["targets_2d"].append(s["targets"].reshape(-1))
        cols_t["chosen_plane"].append([0] * k)
        cols_t["chosen_candidate"].append([0] * k)
        cols_t["iou"].append(np.ones(k, np.float32))
        cols_t["moved"].append([False] * k)
    for kind, cols in (("filtered", cols_f), ("targets", cols_t)):
        (root / kind).mkdir(parents=True, exist_ok=True)
        path = write_part(root / kind, kind, cols, {"recursion": root.name})
        if schema_version == 2:
            table, extra = read_table(path, kind, 3)
            write_table(path, table.drop_columns(["image_digest"]), kind, 2, extra)
    return LabelsVersion(read_artifact(root / "filtered", "filtered", 2)[0],
                         read_artifact(root / "targets", "targets", 2)[0], root.name)


def known_pair() -> tuple[list[dict], list[dict]]:
    """A and B: car_2 removed, chair_2 added; 3 targets moved by 5, 0.5 and 2 px (one more by
    1e-4 px, below tol); 7 label changes, 4 pixels became uncertain, 3 became certain; one
    depth direction flipped; one sample's labels made from another image."""
    ids = [("car_0", CARS), ("car_1", CARS), ("car_2", CARS), ("chair_0", CHAIRS),
           ("chair_1", CHAIRS)]
    a = [base_sample(s, c) for s, c in ids]
    b = [{**s, "label": s["label"].copy(), "targets": s["targets"].copy()} for s in a[:2] + a[3:]]
    b.append(base_sample("chair_2", CHAIRS))
    car0, car1, chair0, chair1 = b[:4]
    car0["targets"][0] += (3.0, 4.0)  # 5 px
    car1["targets"][5, 1] += 0.5
    chair0["targets"][2, 0] += 1e-4  # below tol: unchanged
    chair1["targets"][9, 0] += 2.0
    car0["label"][5, :7] = 2  # 7 certain pixels change class
    car1["label"][8, :4] = 255  # 4 become uncertain
    chair0["label"][0, :3] = 3  # 3 become certain
    chair1["direction"] = -1
    chair1["digest"] = "another image"
    return a, b


def check_known(d: dict) -> None:
    """The JSON form of the diff of :func:`known_pair`."""
    o, car, chair = d["overall"], d["per_category"][CARS], d["per_category"][CHAIRS]
    assert d["categories"] == sorted([CARS, CHAIRS])
    assert d["samples_added"] == ["chair_2"] and d["samples_removed"] == ["car_2"]
    assert o["samples"] == {"a": 5, "b": 5, "added": 1, "removed": 1, "common": 4}
    assert car["samples"] == {"a": 3, "b": 2, "added": 0, "removed": 1, "common": 2}
    assert chair["samples"] == {"a": 2, "b": 3, "added": 1, "removed": 0, "common": 2}
    assert o["targets"] == {"keypoints_compared": 2 * K[CARS] + 2 * K[CHAIRS],
                            "keypoints_changed": 3, "keypoints_finiteness_changed": 0,
                            "displacement_mean_px": pytest.approx(7.5 / 3, abs=1e-6),
                            "displacement_max_px": pytest.approx(5.0, abs=1e-6)}
    assert car["targets"]["keypoints_changed"] == 2
    assert car["targets"]["displacement_mean_px"] == pytest.approx(2.75, abs=1e-6)
    assert car["targets"]["displacement_max_px"] == pytest.approx(5.0, abs=1e-6)
    assert chair["targets"]["keypoints_changed"] == 1
    assert chair["targets"]["displacement_mean_px"] == pytest.approx(2.0, abs=1e-6)
    assert o["pixels"] == {"compared": 4 * SIZE * SIZE, "label_changed": 7,
                           "certainty_changed": 7, "became_uncertain": 4, "became_certain": 3}
    assert car["pixels"] == {"compared": 2 * SIZE * SIZE, "label_changed": 7,
                             "certainty_changed": 4, "became_uncertain": 4, "became_certain": 0}
    assert chair["pixels"]["became_certain"] == 3 and chair["pixels"]["label_changed"] == 0
    directions = [x["direction_changed"] for x in (o, car, chair)]
    assert directions == [1, 0, 1]
    assert [x["image_changed"] for x in (o, car, chair)] == [1, 0, 1]


def env() -> dict[str, str]:
    path = os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    bindir = str(Path(sys.executable).parent)
    return {**os.environ, "PYTHONPATH": path, "PATH": bindir + os.pathsep + os.environ["PATH"],
            "DVC_NO_ANALYTICS": "1"}


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(args, cwd=cwd, env=env(), capture_output=True, text=True, timeout=120)


def pph(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return run([sys.executable, "-m", "pph", *args], cwd)


# ---------------------------------------------------------------------------------------------
# library


def test_library_known_differences(tmp_path):
    a, b = known_pair()
    va, vb = write_version(tmp_path / "A", a), write_version(tmp_path / "B", b)
    diff = diff_labels(va, vb, tol_px=1e-3, chunk=2)  # chunk < samples: batches are summed
    check_known(as_dict(diff))
    assert diff.overall.targets.displacement_max_px == pytest.approx(5.0, abs=1e-6)
    # a looser tolerance drops the 0.5 px move; the same version against itself is all zeros
    assert diff_labels(va, vb, tol_px=1.0).overall.targets.keypoints_changed == 2
    same = diff_labels(va, va).overall
    assert same.samples.common == 5 and same.targets.keypoints_changed == 0
    assert same.targets.displacement_mean_px is None
    assert same.pixels.label_changed == same.pixels.certainty_changed == same.direction_changed == 0
    text = format_table(diff, "A", "B")
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("category"))
    rows = lines[header:header + 4]
    assert [r.split()[0] for r in rows] == ["category", CARS, CHAIRS, "all"]
    assert len({len(r) for r in rows}) == 1  # aligned columns
    assert "3/44" in rows[3] and "removed: car_2" in text
    assert rows[3].split()[-1] == "1" and "note: 1 common samples were made from other" in text


def test_library_nonfinite_and_errors(tmp_path):
    a = [base_sample("car_0", CARS)]
    b = [{**a[0], "targets": a[0]["targets"].copy()}]
    b[0]["targets"][1] = np.nan
    t = diff_labels(write_version(tmp_path / "A", a), write_version(tmp_path / "B", b)).overall
    assert (t.targets.keypoints_changed, t.targets.keypoints_finiteness_changed) == (1, 1)
    assert t.targets.displacement_mean_px is None
    # a common sample with another category, or a map of another size: one clear error
    c = [{**a[0], "category": CHAIRS, "targets": np.zeros((K[CHAIRS], 2), np.float32)}]
    with pytest.raises(DataError, match="car_0: column category"):
        diff_labels(write_version(tmp_path / "A", a), write_version(tmp_path / "C", c))
    d = [{**a[0], "label": np.ones((SIZE * 2, SIZE), np.uint8)}]
    with pytest.raises(DataError, match="expected image size"):
        diff_labels(write_version(tmp_path / "A", a), write_version(tmp_path / "D", d))


# ---------------------------------------------------------------------------------------------
# command, between the recursions of one workspace


def test_cli_between_recursions(tmp_path):
    a, b = known_pair()
    write_version(tmp_path / "data" / "r1", a)
    write_version(tmp_path / "data" / "r2", b)
    res = pph("labels", "diff", "r1", "r2", "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["schema"] == "pph.labels_diff" and out["version"] == 1
    assert out["a"] == {"rev": None, "recursion": "r1"} and out["tol_px"] == 1e-3
    check_known(out)
    # errors: one line, exit 2 (in-process, same code path)
    runner = CliRunner()
    missing = runner.invoke(app, ["diff", "r1", "r7", "--repo", str(tmp_path)])
    assert missing.exit_code == 2
    assert missing.stderr.strip().count("\n") == 0 and "data/r7/filtered" in missing.stderr
    # recursion 0 never has pseudo-labels: said so, not "run the stage that writes it"
    r0 = runner.invoke(app, ["diff", "r0", "r1", "--repo", str(tmp_path)])
    assert r0.exit_code == 2 and r0.stderr.strip().count("\n") == 0
    assert "recursion 0 has no pseudo-labels" in r0.stderr and "run the stage" not in r0.stderr
    # a targets directory holding a filtered artifact: schema mismatch
    (tmp_path / "data" / "r3").mkdir()
    for kind in ("filtered", "targets"):
        (tmp_path / "data" / "r3" / kind).symlink_to(tmp_path / "data" / "r1" / "filtered")
    bad = runner.invoke(app, ["diff", "r1", "r3", "--repo", str(tmp_path)])
    assert bad.exit_code == 2 and "pph.schema: expected 'targets'" in bad.stderr
    wrong = runner.invoke(app, ["diff", "r1", "HEAD:x", "--repo", str(tmp_path)])
    assert wrong.exit_code == 2 and "expected rK, REV or REV:rK" in wrong.stderr
    # labels written before rows carried image digests (schema v2) compare as they did
    write_version(tmp_path / "data" / "r4", a, schema_version=2)
    old = runner.invoke(app, ["diff", "r4", "r2", "--json", "--repo", str(tmp_path)])
    assert old.exit_code == 0, old.stderr
    def without_images(counts: dict) -> dict:
        return {k: v for k, v in counts.items() if k != "image_changed"}

    old_json = json.loads(old.stdout)
    assert old_json["overall"]["image_changed"] is None  # v2 records no image digests
    assert without_images(old_json["overall"]) == without_images(out["overall"])
    assert {c: without_images(v) for c, v in old_json["per_category"].items()} == {
        c: without_images(v) for c, v in out["per_category"].items()}


# ---------------------------------------------------------------------------------------------
# command, between two git revisions of a DVC repository

GEN = '''\
"""Writes data/r1/{filtered,targets}: search.shift moves car keypoint 0 and widens the
uncertain band; shift >= 2 adds a sample."""
import numpy as np, yaml
from pathlib import Path
from tests.test_labels_diff import CARS, CHAIRS, base_sample, write_version

shift = float(yaml.safe_load(open("params.yaml"))["search"]["shift"])
samples = [base_sample(s, c) for s, c in [("car_0", CARS), ("car_1", CARS), ("chair_0", CHAIRS)]]
if shift >= 2:
    samples.append(base_sample("chair_1", CHAIRS))
for s in samples:
    s["label"][: int(shift)] = 255
    if s["category"] == CARS:
        s["targets"][0, 0] += shift
write_version(Path("data/r1"), samples)
'''

DVC_YAML = '''\
stages:
  search:
    cmd: python gen.py
    deps:
      - gen.py
    params:
      - search.shift
    outs:
      - data/r1/filtered
      - data/r1/targets
'''


def test_cli_between_git_revisions(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    (repo / "gen.py").write_text(GEN)
    (repo / "dvc.yaml").write_text(DVC_YAML)
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    dvc = [sys.executable, "-m", "dvc"]

    def ok(args: list[str]) -> None:
        res = run(args, repo)
        assert res.returncode == 0, f"{args}: {res.stdout}{res.stderr}"

    ok(["git", "init", "-q"])
    ok([*dvc, "init", "-q"])
    for shift in (1.0, 2.0):
        (repo / "params.yaml").write_text(textwrap.dedent(f"search:\n  shift: {shift}\n"))
        ok([*dvc, "repro", "-q"])
        ok(["git", "add", "-A"])
        ok([*git, "commit", "-qm", f"shift {shift}"])
    res = pph("labels", "diff", "HEAD~1:r1", "HEAD:r1", "--json", cwd=repo)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    o, car = out["overall"], out["per_category"][CARS]
    assert out["a"] == {"rev": "HEAD~1", "recursion": "r1"}
    assert out["samples_added"] == ["chair_1"] and out["samples_removed"] == []
    assert o["samples"]["common"] == 3
    assert o["targets"]["keypoints_changed"] == car["targets"]["keypoints_changed"] == 2
    assert o["targets"]["displacement_mean_px"] == pytest.approx(1.0, abs=1e-5)
    assert o["pixels"]["became_uncertain"] == 3 * SIZE and o["pixels"]["label_changed"] == 0
    # a plain REV takes --recursion; the text table names both versions
    runner = CliRunner()  # in-process from here on (same code path, no interpreter start)
    text = runner.invoke(app, ["diff", "HEAD~1", "HEAD", "-r", "r1", "--repo", str(repo)])
    assert text.exit_code == 0 and "A: HEAD~1:r1   B: HEAD:r1" in text.stdout, text.stderr
    for args, msg in ((["nope:r1", "HEAD:r1"], "unknown Git revision 'nope'"),
                      (["HEAD~1:r2", "HEAD:r1"], "HEAD~1:data/r2/filtered: not found")):
        bad = runner.invoke(app, ["diff", *args, "--repo", str(repo)])
        assert bad.exit_code == 2 and msg in bad.stderr, bad.stderr
        assert bad.stderr.strip().count("\n") == 0
    # the old revision's artifacts in neither the cache nor a remote: one line, the revision,
    # the path and the commands that fetch or remake them
    shutil.rmtree(repo / ".dvc" / "cache")
    bad = runner.invoke(app, ["diff", "HEAD~1:r1", "HEAD:r1", "--repo", str(repo)])
    assert bad.exit_code == 2 and bad.stderr.strip().count("\n") == 0, bad.stderr
    assert "HEAD~1:data/r1/filtered: tracked at that revision, but its data is neither" in (
        bad.stderr) and "dvc fetch -A" in bad.stderr and "dvc repro" in bad.stderr
