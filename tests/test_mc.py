"""mc_certainty against a per-pixel loop reference (scipy softmax + scipy Welch test)."""

import warnings

import numpy as np
import pytest
import torch
from defaults import committed_params
from scipy import special, stats

from pipeline.pseudo.mc import MCResult, mc_certainty, mean_softmax


def reference(logits, alpha=0.05):
    """Per-pixel loops: mean softmax, first/second argmax, scipy's Welch test."""
    logits = np.asarray(logits, dtype=np.float64)
    n_batch, _, n_classes, height, width = logits.shape
    labels = np.zeros((n_batch, height, width), np.uint8)
    second = np.zeros_like(labels)
    p_value = np.zeros((n_batch, height, width))
    mean_prob = np.zeros((n_batch, height, width))
    for b in range(n_batch):
        for v in range(height):
            for u in range(width):
                z = logits[b, :, :, v, u]  # (N_D, S)
                prob = special.softmax(z, axis=1).mean(axis=0)  # (S,)
                m = int(np.argmax(prob))
                rest = [s for s in range(n_classes) if s != m]
                n = rest[int(np.argmax(prob[rest]))]
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    p = stats.ttest_ind(z[:, m], z[:, n], equal_var=False).pvalue
                if np.isnan(p):  # documented: both variances zero, equal means -> p = 1
                    assert np.ptp(z[:, m]) == 0 and np.ptp(z[:, n]) == 0
                    p = 1.0
                labels[b, v, u], second[b, v, u] = m, n
                p_value[b, v, u] = p
                mean_prob[b, v, u] = prob[m]
    return labels, second, p_value, p_value < alpha, mean_prob


def assert_matches(res, ref):
    labels, second, p_value, certain, mean_prob = ref
    assert isinstance(res, MCResult)
    assert res.labels.dtype == np.uint8 and res.second.dtype == np.uint8
    assert res.p_value.dtype == np.float32 and res.mean_prob.dtype == np.float32
    assert res.certain.dtype == np.bool_
    np.testing.assert_array_equal(res.labels, labels)
    np.testing.assert_array_equal(res.second, second)
    np.testing.assert_allclose(res.p_value, p_value, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(res.certain, certain)
    np.testing.assert_allclose(res.mean_prob, mean_prob, rtol=1e-6)


def random_logits(seed, shape=(2, 8, 5, 4, 6)):
    rng = np.random.default_rng(seed)
    base = rng.normal(0.0, 2.0, size=(shape[0], 1, *shape[2:]))
    return (base + rng.normal(0.0, 1.0, size=shape)).astype(np.float32)


@pytest.mark.parametrize("seed", [0, 1])
def test_numpy_matches_loop_reference(seed):
    logits = random_logits(seed)
    assert_matches(mc_certainty(logits), reference(logits))


def test_torch_matches_numpy_and_reference():
    logits = random_logits(2)
    res_t = mc_certainty(torch.from_numpy(logits))
    assert_matches(res_t, reference(logits))
    res_n = mc_certainty(logits)
    np.testing.assert_array_equal(res_t.labels, res_n.labels)
    np.testing.assert_allclose(res_t.p_value, res_n.p_value, rtol=1e-6, atol=1e-7)


def test_a_precomputed_mean_softmax_gives_the_same_result():
    logits = torch.from_numpy(random_logits(3))
    mean = mean_softmax(logits)
    before = mean.clone()
    given, computed = mc_certainty(logits, mean_prob=mean), mc_certainty(logits)
    for a, b in zip(given, computed, strict=True):
        np.testing.assert_array_equal(a, b)
    assert torch.equal(mean, before)  # the caller's mean is left as it was
    with pytest.raises(ValueError, match="mean_prob"):
        mc_certainty(logits, mean_prob=mean[:, :1])
    with pytest.raises(ValueError, match="mean_prob"):
        mc_certainty(logits.numpy(), mean_prob=mean)


def test_alpha_is_a_strict_threshold():
    logits = random_logits(3)
    res = mc_certainty(logits, alpha=0.3)
    np.testing.assert_array_equal(res.certain, res.p_value < np.float32(0.3))
    assert mc_certainty(logits, alpha=1.0).certain.sum() >= res.certain.sum()


def test_ties_go_to_lower_class():
    logits = np.zeros((1, 3, 4, 1, 2), np.float32)
    logits[0, :, 2, 0, 1] = 1.0  # class 2 best at pixel 1; classes 0, 1, 3 tie behind it
    res = mc_certainty(logits)
    assert res.labels.tolist() == [[[0, 2]]]
    assert res.second.tolist() == [[[1, 0]]]
    # all passes equal: zero variances; equal logits -> p = 1, different -> p = 0
    assert res.p_value.tolist() == [[[1.0, 0.0]]]
    assert res.certain.tolist() == [[[False, True]]]


def test_identical_passes_are_certain_unless_tied():
    rng = np.random.default_rng(4)
    one = rng.normal(size=(1, 1, 6, 3, 3)).astype(np.float32)
    logits = np.repeat(one, 5, axis=1)  # dropout off: every pass identical
    res = mc_certainty(logits)
    assert res.certain.all() and (res.p_value == 0).all()


def test_nonfinite_logits_are_never_certain():
    logits = random_logits(5)
    logits[0, 0, :, 1, 1] = np.nan
    res = mc_certainty(logits)
    assert np.isnan(res.p_value[0, 1, 1]) and not res.certain[0, 1, 1]


def test_input_errors():
    with pytest.raises(ValueError, match=r"\(B, N_D, S, H, W\)"):
        mc_certainty(np.zeros((2, 3, 4, 5), np.float32))
    with pytest.raises(ValueError, match="N_D >= 2"):
        mc_certainty(np.zeros((1, 1, 3, 2, 2), np.float32))
    with pytest.raises(ValueError, match="S <= 255"):
        mc_certainty(np.zeros((1, 2, 256, 1, 1), np.float32))
    with pytest.raises(ValueError, match="float"):
        mc_certainty(np.zeros((1, 2, 3, 2, 2), np.int64))
    with pytest.raises(ValueError, match="alpha"):
        mc_certainty(np.zeros((1, 2, 3, 2, 2), np.float32), alpha=0.0)


def test_the_welch_level_tightens_by_recursion_depth():
    """infer.alpha_decay: recursion K (its place in the prev chain, r1 first) tests at
    alpha * decay^(K-1), against a loop that multiplies once per step of the chain; decay 1
    keeps the level bit for bit; bad levels, factors and recursions are one-line errors."""
    from pipeline.pseudo.inference import recursion_alpha
    from pph.config import ConfigError, load_config
    from stages.infer import infer_alpha

    params = committed_params()
    cfg = load_config(params, ["infer.alpha=0.05", "infer.alpha_decay=0.2"])
    level = 0.05
    for name in cfg.recursion_names()[1:]:
        assert infer_alpha(cfg, name) == pytest.approx(level, rel=1e-12)
        level *= 0.2
    fixed = load_config(params, ["infer.alpha=0.05", "infer.alpha_decay=1.0"])
    assert [infer_alpha(fixed, n) for n in ("r1", "r2", "r3")] == [0.05, 0.05, 0.05]
    with pytest.raises(ConfigError, match=r"infer.alpha_decay: expected a factor in \(0, 1\]"):
        infer_alpha(load_config(params, ["infer.alpha_decay=1.5"]), "r1")
    with pytest.raises(ConfigError, match=r"infer.alpha: expected a level in \(0, 1\)"):
        infer_alpha(load_config(params, ["infer.alpha=0"]), "r1")
    with pytest.raises(ConfigError, match=r"no recursion 'r0' to pseudo-label"):
        infer_alpha(cfg, "r0")
    with pytest.raises(ValueError, match="recursion depth"):
        recursion_alpha(0.05, 0.5, 0)


def test_infer_names_the_params_file_it_read(tmp_path):
    """``-r`` outside the params' recursions: the line names the file given with --params (it
    said params.yaml whatever the file), before any model or data is read."""
    import subprocess
    import sys

    params = tmp_path / "mine.yaml"
    params.write_text(committed_params().read_text())
    res = subprocess.run(
        [sys.executable, "-m", "pph", "infer", "-r", "r7", "--params", str(params),
         "--model", "none.pt", "--data", "none.parquet", "--out", "mc", "--no-progress"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines() == [
        f"error: {params}: recursions: no recursion 'r7' to pseudo-label for (known: r1, r2, r3)"
    ]
    assert not (tmp_path / "mc").exists()
