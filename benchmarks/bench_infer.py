"""MC-dropout inference: segmentation-branch-only repetition vs N_D full forward passes.

The paper's MC step needs N_D stochastic segmentations per unlabeled image. Running the whole
network N_D times repeats the backbone, transformer and lifter for nothing; ``mc_predict``
runs them once and repeats only T_S, with the N_D passes batched in one tensor. Both sides are
timed in one run on the same images and model (the committed ``params.yaml``'s network, image
size, N_D and batch, 2 threads; not the workspace's file, which ``dvc exp run`` rewrites),
interleaved over ``REPEATS`` repeats (medians; the machine's load varies). Goal: at least 5x.

Also timed, as "previous": ``mc_predict`` with the decoder as it was before the fused dropout
(torch's ``F.dropout`` and the features repeated N_D times in memory first, NCHW), so the
JSON holds today's figure beside the one it replaces.

Run as ``python -m benchmarks.bench_infer [--quick]``; writes ``reports/bench/infer.json``.
"""

from __future__ import annotations

import contextlib
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.settings import bench_main, committed_params
from pipeline.hulls import load_hulls
from pipeline.nets import build_model
from pipeline.pseudo.inference import mc_predict
from pph.build import build_model_args
from pph.config import load_config

GOAL = 5.0
REPEATS = 3


@contextlib.contextmanager
def previous_decoder(decoder):
    """The MC decoder before the fused dropout: torch's dropout, features repeated first."""

    def drop(x, copies=1):
        active = decoder.training or decoder.mc_dropout
        return torch.nn.functional.dropout(x, decoder.dropout, training=active)

    def forward_mc(features, n_samples, upsample=True):
        f4, f8, f16 = features
        x = decoder.input_block(f16).repeat(n_samples, 1, 1, 1)
        skips = [
            block(f).repeat(n_samples, 1, 1, 1)
            for block, f in zip(decoder.skip_blocks, (f8, f4), strict=True)
        ]
        logits = decoder._decode(x, skips, upsample)
        return logits.view(n_samples, f16.shape[0], *logits.shape[1:])

    decoder._drop, decoder.forward_mc = drop, forward_mc
    try:
        yield
    finally:
        del decoder._drop, decoder.forward_mc


@torch.no_grad()
def full_passes(model, images: np.ndarray, class_mask: np.ndarray, n_dropout: int, batch: int):
    """Reference: N_D complete forward passes with dropout on (what MC dropout costs naively)."""
    model.eval()
    model.set_mc_dropout(True)
    for start in range(0, len(images), batch):
        x = torch.from_numpy(images[start : start + batch]).permute(0, 3, 1, 2).float() / 255.0
        cm = torch.from_numpy(class_mask[start : start + batch])
        for _ in range(n_dropout):
            model(x, cm)
    model.set_mc_dropout(False)


def run(quick: bool = False) -> dict:
    torch.set_num_threads(2)
    with tempfile.TemporaryDirectory() as tmp:
        params, source = committed_params(Path(tmp))
        cfg = load_config(params)
    hulls = load_hulls(cfg.data.hulls)
    torch.manual_seed(0)
    model = build_model(build_model_args(cfg, hulls))
    n_images = 8 if quick else 32
    n_dropout = cfg.infer.n_dropout
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (n_images, cfg.data.image_size, cfg.data.image_size, 3), np.uint8)
    cat = hulls.category_names[0]
    class_mask = np.repeat(hulls.class_mask(cat)[None], n_images, 0)
    mc_predict(model, images[:2], class_mask[:2], 4, 0.05, 2, progress=False)  # warm-up

    def mc() -> None:
        mc_predict(
            model,
            images,
            class_mask,
            n_dropout,
            cfg.infer.alpha,
            cfg.infer.batch_size,
            progress=False,
        )

    def previous() -> None:
        with previous_decoder(model.segmentation):
            mc()

    times: dict[str, list[float]] = {"mc": [], "previous": [], "full": []}
    for _ in range(1 if quick else REPEATS):
        for name, fn in (
            ("mc", mc),
            ("previous", previous),
            (
                "full",
                lambda: full_passes(model, images, class_mask, n_dropout, cfg.infer.batch_size),
            ),
        ):
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) / n_images)
    t_mc, t_prev, t_full = (statistics.median(times[k]) for k in ("mc", "previous", "full"))
    ratios = [f / m for f, m in zip(times["full"], times["mc"], strict=True)]
    return {
        "benchmark": "infer",
        "settings": {
            "params": source,
            "n_dropout": n_dropout,
            "alpha": cfg.infer.alpha,
            "batch_size": cfg.infer.batch_size,
            "image_size": cfg.data.image_size,
        },
        "threads": torch.get_num_threads(),
        "images": n_images,
        "n_dropout": n_dropout,
        "repeats_s_per_image": times,
        "mc_predict_s_per_image": t_mc,
        "previous_mc_predict_s_per_image": t_prev,
        "full_passes_s_per_image": t_full,
        "speedup": statistics.median(ratios),
        "speedup_over_previous": t_prev / t_mc,
        "goal_speedup": GOAL,
        "goal_met": statistics.median(ratios) >= GOAL,
        "note": "mc_predict includes the Welch test; the reference does not",
    }


def show(r: dict) -> None:
    """Print both sides' time per image and the speed-up."""
    print(f"MC inference, N_D={r['n_dropout']}, {r['images']} images, {r['threads']} threads")
    mc_ms, full_ms = r["mc_predict_s_per_image"] * 1e3, r["full_passes_s_per_image"] * 1e3
    print(f"  segmentation-only repetition (mc_predict): {mc_ms:8.1f} ms/image")
    print(f"  N_D full forward passes (reference):       {full_ms:8.1f} ms/image")
    prev_ms = r["previous_mc_predict_s_per_image"] * 1e3
    print(
        f"  previous mc_predict (torch dropout, repeat): {prev_ms:6.1f} ms/image"
        f" ({r['speedup_over_previous']:.2f}x slower than today's)"
    )
    print(
        f"  speed-up {r['speedup']:.1f}x, median of the repeats' ratios"
        f" (goal >= {GOAL}x: {'met' if r['goal_met'] else 'NOT met'})"
    )


def main(argv: list[str] | None = None) -> None:
    bench_main(argv, __doc__, run, show, "infer", "8 images instead of 32")


if __name__ == "__main__":
    main()
