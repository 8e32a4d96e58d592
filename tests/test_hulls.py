"""Hull format, global indexing and the PPH rules, through the library and `pph hulls`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.hulls import HullError, check_hulls, dump_hulls, load_hulls, parse_hulls
from pipeline.hulls.check import triangulate
from pipeline.hulls.templates import builtin_templates

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "pph", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def synthetic_yaml() -> dict:
    return yaml.safe_load(dump_hulls(load_hulls("synthetic")))


def test_builtin_roundtrip_and_indexing():
    h = load_hulls("synthetic")
    again = parse_hulls(dump_hulls(h), "synthetic")
    assert again == h
    assert h.num_keypoints == sum(c.num_keypoints for c in h.categories.values())
    assert h.num_classes == h.num_planes + 1
    names = h.class_names()
    assert names[0] == "background" and len(names) == h.num_classes
    gp = h.global_planes()
    for cat in h.category_names:
        sl, ps = h.keypoint_slice(cat), h.plane_slice(cat)
        rows = gp[ps]
        real = rows[rows >= 0]
        assert real.min() >= sl.start and real.max() < sl.stop
        assert h.class_offset(cat) == ps.start
        assert h.class_mask(cat).sum() == sl.stop - sl.start
    # the slices tile the global vector
    starts = [h.keypoint_slice(c).start for c in h.category_names]
    assert starts == sorted(starts) and starts[0] == 0


def test_builtin_sets_pass_checks():
    h = load_hulls("synthetic")
    report = check_hulls(h, builtin_templates(h))
    assert report.ok, report.violations
    assert set(report.checked) == set(h.category_names)
    assert max(p.nonplanarity_max for p in report.planes) < 1e-6


def test_cli_check_builtins_and_export():
    res = run_cli("hulls", "check")
    assert res.returncode == 0, res.stderr
    assert "synthetic:" in res.stdout
    res = run_cli("hulls", "export", "synthetic")
    assert res.returncode == 0
    assert parse_hulls(res.stdout, "x") == load_hulls("synthetic").__class__(
        "x", load_hulls("synthetic").categories
    )


def test_cli_check_of_a_missing_file_is_an_error_not_a_violation(tmp_path):
    res = run_cli("hulls", "check", str(tmp_path / "missing.yaml"))
    assert res.returncode == 2 and res.stderr.strip().count("\n") == 0
    assert res.stderr.startswith(f"error: {tmp_path / 'missing.yaml'}: no such hull file")


def test_keypoint_in_no_plane_is_named(tmp_path):
    data = synthetic_yaml()
    planes = data["categories"]["car"]["planes"]
    for name in planes:
        planes[name] = [k for k in planes[name] if k != "left_front_wheel"]
    path = tmp_path / "hulls.yaml"
    path.write_text(yaml.safe_dump(data))
    res = run_cli("hulls", "check", str(path))
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln]
    assert any(
        "category car" in ln and "left_front_wheel" in ln and "no plane" in ln for ln in lines
    )
    assert "Traceback" not in res.stderr


def test_crossing_planes_are_named(tmp_path):
    data = synthetic_yaml()
    # a diagonal plane through the inside of the tv box crosses the screen and the back
    data["categories"]["tvmonitor"]["planes"]["diagonal"] = [
        "front_bottom_left",
        "front_top_right",
        "back_top_right",
        "back_bottom_left",
    ]
    path = tmp_path / "hulls.yaml"
    path.write_text(yaml.safe_dump(data))
    res = run_cli("hulls", "check", str(path))
    assert res.returncode == 2
    assert "planes" in res.stderr and "diagonal" in res.stderr and "tvmonitor" in res.stderr


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (
            lambda d: d["categories"]["car"]["planes"].update(
                roof=["left_back_trunk", "left_back_trunk", "right_back_trunk"]
            ),
            "at least 3 distinct",
        ),
        (
            lambda d: d["categories"]["car"]["planes"].update(
                roof=["left_back_trunk", "nose", "right_back_trunk"]
            ),
            "keypoint nose is not among",
        ),
        (lambda d: d["categories"]["car"]["keypoints"].append("left_back_trunk"), "listed twice"),
        (lambda d: d["categories"]["car"].update(extra=1), "exactly the fields"),
    ],
)
def test_structural_violations(mutate, fragment):
    data = synthetic_yaml()
    mutate(data)
    with pytest.raises(HullError) as exc:
        parse_hulls(yaml.safe_dump(data), "x")
    assert any(fragment in v for v in exc.value.violations)


def test_duplicate_plane_name_is_refused():
    text = dump_hulls(load_hulls("synthetic")).replace("      roof:", "      left:", 1)
    with pytest.raises(HullError, match="duplicate name 'left'"):
        parse_hulls(text, "x")


def test_coplanar_overlap_and_shared_edge():
    from pipeline.hulls.model import CategoryHull, HullSet

    kps = ("a", "b", "c", "d", "e", "f")
    box = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0]], float)
    ok = HullSet(
        "t", {"s": CategoryHull("s", kps, {"p": ("a", "b", "c", "d"), "q": ("b", "e", "f", "c")})}
    )
    assert check_hulls(ok, {"s": box}).ok  # meet along the shared edge b-c only
    overlap = HullSet(
        "t", {"s": CategoryHull("s", kps, {"p": ("a", "e", "f", "d"), "q": ("b", "e", "f", "c")})}
    )
    assert not check_hulls(overlap, {"s": box}).ok  # q lies inside p


def test_triangulate_nonconvex():
    # an L-shaped polygon: ear clipping must not produce a triangle outside it
    poly = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]], float)
    tris = triangulate(poly)
    area = sum(0.5 * abs(np.cross(poly[b] - poly[a], poly[c] - poly[a])[2]) for a, b, c in tris)
    assert len(tris) == 4 and area == pytest.approx(3.0)
