"""The benchmark report's throughput section, from the JSON that ``make bench`` writes.

``benchmarks.bench_train`` (``reports/bench/train.json``) times the real ``train`` stage beside a
reference commit and splits a step into its phases; ``benchmarks.bench_recursion``
(``reports/bench/recursion.json``) times one recursion's stages. Either may be missing (the
benchmarks were not run); the section then says which command writes it.
"""

from __future__ import annotations


def _train_lines(train: dict) -> list[str]:
    ips, med = train["images_per_second"], train["median_seconds_per_step"]
    settings = train["settings"]
    lines = [
        f"**Training** (`python -m benchmarks.bench_train`, {settings['params']}, batch "
        f"{settings['batch_size']}, {settings['image_size']} px, numerics {train['numerics']}): "
        f"{ips['today']:.1f} images/s ({1000 * med['today']:.0f} ms per step)"
    ]
    if train.get("reference"):
        goal = f"goal {train['goal_speedup']:g}x" if "goal_speedup" in train else "goal"
        verdict = "met" if train["goal_met"] else "not met"
        lines[0] += (f" against {ips['reference']:.1f} images/s ({1000 * med['reference']:.0f} "
                     f"ms) at commit {train['reference']}, measured in the same run: "
                     f"{train['speedup']:.2f}x ({goal}: {verdict}).")
    else:
        lines[0] += "; no reference was measured."
    split = ", ".join(f"{p} {1000 * v:.1f}" for p, v in train["phase_seconds"].items())
    lines.append(f"- one step, ms: {split}")
    ops = list(train["top_ops_ms_per_step"].items())[:6]
    top = ", ".join(f"`{k.removeprefix('aten::')}` {v:.1f}" for k, v in ops)
    lines.append(f"- largest operators by self time, ms per step: {top}")
    return lines


def _recursion_lines(recursion: dict) -> list[str]:
    split = ", ".join(f"{k} {v:.1f}" for k, v in recursion["stage_seconds"].items())
    settings = recursion["settings"]
    verdict = "met" if recursion["goal_seconds_met"] else "not met"
    quick = ", --quick" if recursion["quick"] else ""
    return [
        f"**One recursion** (`python -m benchmarks.bench_recursion`{quick}, "
        f"{settings['recursion']} of the default profile, {settings['params']['today']}): "
        f"{recursion['total_seconds']:.1f} s (goal {recursion['goal_seconds']:.0f} s: "
        f"{verdict}); per stage, s: {split}."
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
    machines = sorted({f"{r['machine']}, {r['torch_threads']} torch threads"
                       for r in (train, recursion) if r})
    if machines:
        lines += ["", f"Machine: {'; '.join(machines)}. Speed figures compare runs made side "
                      "by side: the machine's speed drifts within a session."]
    return "\n".join(lines)
