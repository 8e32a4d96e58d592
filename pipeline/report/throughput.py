"""The benchmark report's throughput section, from the JSON that ``make bench`` writes.

``benchmarks.bench_train`` (``reports/bench/train.json``) times the real ``train`` stage beside a
reference commit and splits a step into its phases; ``benchmarks.bench_recursion``
(``reports/bench/recursion.json``) times one recursion's stages. Either may be missing (the
benchmarks were not run); the section then says which command writes it.
"""

from __future__ import annotations

PHASES = ("batch", "forward", "loss", "backward", "optimizer")


def _train_lines(train: dict) -> list[str]:
    ips, med = train["images_per_second"], train["median_seconds_per_step"]
    settings = train.get("settings", {})
    lines = [
        f"**Training** (`python -m benchmarks.bench_train`, {settings.get('params', '?')}, batch "
        f"{settings.get('batch_size', '?')}, {settings.get('image_size', '?')} px, "
        f"{train.get('torch_threads', '?')} threads, numerics {train.get('numerics', '?')}): "
        f"{ips['today']:.1f} images/s ({1000 * med['today']:.0f} ms per step)"
    ]
    if train.get("reference") and "reference" in ips:
        verdict = "met" if train["goal_met"] else "not met"
        lines[0] += (f" against {ips['reference']:.1f} images/s ({1000 * med['reference']:.0f} "
                     f"ms) at commit {train['reference']}, measured in the same run: "
                     f"{train['speedup']:.2f}x (goal 2x: {verdict}).")
    else:
        lines[0] += "; no reference was measured."
    phases = train.get("phase_seconds") or {}
    if phases:
        split = ", ".join(f"{p} {1000 * phases[p]:.1f}" for p in PHASES if p in phases)
        lines.append(f"- one step, ms: {split}")
    ops = train.get("top_ops_ms_per_step") or {}
    if ops:
        top = ", ".join(f"`{k.removeprefix('aten::')}` {v:.1f}" for k, v in list(ops.items())[:6])
        lines.append(f"- largest operators by self time, ms per step: {top}")
    return lines


def _recursion_lines(recursion: dict) -> list[str]:
    stages = recursion["stage_seconds"]
    split = ", ".join(f"{k} {v:.1f}" for k, v in stages.items())
    params = recursion.get("settings", {}).get("params", {})
    source = params.get("today", "?") if isinstance(params, dict) else params
    goal = recursion.get("goal_seconds")
    met = recursion.get("goal_seconds_met")
    verdict = "" if goal is None else f" (goal {goal:.0f} s: {'met' if met else 'not met'})"
    quick = ", --quick" if recursion.get("quick") else ""
    return [
        f"**One recursion** (`python -m benchmarks.bench_recursion`{quick}, "
        f"{recursion.get('settings', {}).get('recursion', 'r1')} of the default profile, "
        f"{source}): {recursion['total_seconds']:.1f} s{verdict}; per stage, s: {split}."
    ]


def throughput_markdown(train: dict | None, recursion: dict | None) -> str:
    """Markdown of the measured training throughput and recursion time (either may be None)."""
    lines: list[str] = []
    lines += _train_lines(train) if train else [
        "No training throughput measured: run `python -m benchmarks.bench_train` "
        "(or `make bench`)."]
    lines.append("")
    lines += _recursion_lines(recursion) if recursion else [
        "No recursion time measured: run `python -m benchmarks.bench_recursion`."]
    machine = (train or recursion or {}).get("machine")
    if machine:
        lines += ["", f"Machine: {machine}, 2 CPU cores; speed figures are side-by-side runs, "
                      "since this machine's speed drifts within a session."]
    return "\n".join(lines)
