"""The search-quality benchmark's breakdown and oracle direction against loop references."""

import numpy as np

from benchmarks.search_quality import breakdown, oracle_direction


def _loop_breakdown(pred, targ, chosen, gt, vis):
    rows = []
    for p, t, c, g, v in zip(pred, targ, chosen, gt, vis, strict=True):
        for k in range(len(p)):
            rows.append((c[k] >= 0, bool(v[k]), float(np.hypot(*(p[k] - g[k]))),
                         float(np.hypot(*(t[k] - g[k])))))
    out = {}
    tests = {"all": lambda a, b: True, "plane": lambda a, b: a, "no plane": lambda a, b: not a,
             "plane, visible": lambda a, b: a and b, "plane, hidden": lambda a, b: a and not b,
             "no plane, visible": lambda a, b: not a and b,
             "no plane, hidden": lambda a, b: not a and not b}
    for name, f in tests.items():
        sel = [r for r in rows if f(r[0], r[1])]
        out[name] = (len(sel) / len(rows), np.mean([r[2] for r in sel]),
                     np.mean([r[3] for r in sel]))
    return out


def test_breakdown_matches_loops():
    rng = np.random.default_rng(0)
    ks = [4, 6, 5]
    pred = [rng.normal(size=(k, 2)) * 5 for k in ks]
    targ = [p + rng.normal(size=p.shape) for p in pred]
    gt = [rng.normal(size=(k, 2)) * 5 for k in ks]
    chosen = [np.array([0, -1, 2, -1]), np.array([-1, 1, 1, 0, -1, 3]), np.array([2, 2, -1, 0, 1])]
    vis = [np.array([1, 1, 0, 0], bool), np.array([0, 1, 1, 1, 1, 0], bool),
           np.array([1, 0, 1, 1, 0], bool)]
    got = breakdown(pred, targ, chosen, gt, vis)
    ref = _loop_breakdown(pred, targ, chosen, gt, vis)
    assert set(got) == set(ref)
    for name, (share, before, after) in ref.items():
        assert np.isclose(got[name]["share"], share)
        assert np.isclose(got[name]["before_px"], before)
        assert np.isclose(got[name]["after_px"], after)
    assert np.isclose(got["plane"]["share"] + got["no plane"]["share"], 1.0)


def test_oracle_direction_orders_depths_like_the_truth():
    rng = np.random.default_rng(1)
    gt = [rng.normal(size=(7, 3)) for _ in range(6)]
    sign = np.array([1, -1, 1, -1, -1, 1])
    pred = [np.c_[g[:, :2], s * (2.0 * g[:, 2] + 0.5)] for g, s in zip(gt, sign, strict=True)]
    assert (oracle_direction(pred, gt) == sign).all()
