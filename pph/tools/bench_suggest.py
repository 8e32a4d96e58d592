"""``pph benchmark suggest``: one seed's extra labels for the label-choice measurement.

From the seed's 5 % base experiment (``bench-f05``, ``bench-f05-seed1``, ...), through
``dvc.api.DVCFileSystem``: ``pph suggest``'s 50 picks from its last recursion into
``reports/benchmark/suggest/seedK/suggested.csv`` and 50 drawn at random (seed K) into
``seedK-random/suggested.csv``, the files the plan's ``bench-suggest*`` and
``bench-extra-random*`` experiments name as ``data.extra_labeled`` (commit them before running
those); with ``--figure``, ``reports/benchmark/suggest.png``: the top 16 suggestions beside 16
random picks; with ``--ablations``, also ``seedK-no-PART/suggested.csv`` for each part of
:data:`ABLATED`, the 50 picks with that part's weight at 0 (the ``bench-suggest-no-*``
experiments; ``seedK-no-uncertain-rejected``: both pixel parts at 0); with ``--typical``,
``seedK-typical/suggested.csv``: the typicality part alone, an equal share per category
(:data:`TYPICAL`, the ``bench-suggest-typical*`` experiments). Every ranking starts from
:data:`WEIGHTS`, the weights the committed arms were ranked with, whatever ``pph suggest``'s
defaults are now.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from pipeline.report.figures import encode_png
from pipeline.report.suggest_sheet import side_by_side
from pipeline.runtime.atomic import write_bytes, write_text
from pph.tools.suggest import Source, csv_text, fetch_revision, rank_recursion, sheet

FOLDER = Path("reports/benchmark/suggest")
FIGURE = Path("reports/benchmark/suggest.png")
COUNT = 50  # 5 % of the benchmark's 1,000 training samples
SHOWN = 16  # per side of the figure
FIGURE_COLUMNS = 4
DIVERSITY = 0.5
# the weights the committed label-choice arms were ranked with (the suggested arm of every
# seed, and every ablation's starting point); typical came later, at 0
WEIGHTS = {"uncertain": 1.0, "rejected": 1.0, "disagreement": 1.0, "scarcity": 1.0,
           "typical": 0.0}
# the score parts each ablation drops; not scarcity: the benchmark's labeled split has as many
# labels in every category, so that part is the same for every sample (it orders nothing);
# both pixel parts at once after each alone had helped seed 0
ABLATED = (("uncertain",), ("rejected",), ("disagreement",), ("uncertain", "rejected"))
# typical first at a small budget (Hacohen et al. 2022): that part alone, 10 per category
TYPICAL = {part: 1.0 if part == "typical" else 0.0 for part in WEIGHTS}


def suggestion_csv(seed: int, strategy: str, dropped: tuple[str, ...] = ()) -> Path:
    """Where seed ``seed``'s ``score``, ``random`` or ``typical`` extra labels are kept
    (``dropped``: the score parts left out of an ablation's ``score`` picks)."""
    if strategy in ("random", "typical"):
        return FOLDER / f"seed{seed}-{strategy}" / "suggested.csv"
    folder = f"seed{seed}-no-{'-'.join(dropped)}" if dropped else f"seed{seed}"
    return FOLDER / folder / "suggested.csv"


def make_suggestions(seed: int, base: str, recursion: str = "r3", figure: bool = False,
                     ablations: bool = False, typical: bool = False) -> dict[str, Path]:
    """Both CSVs of ``seed`` from experiment ``base`` (and the figure, with ``ablations`` one
    CSV per score part left out, with ``typical`` the :data:`TYPICAL` picks); the paths
    written."""
    written = {}
    with tempfile.TemporaryDirectory(prefix="pph-bench-suggest-") as tmp:
        fetch_revision(base, Path("data"), recursion, Path(tmp))
        source = Source(Path(tmp) / "params.yaml", Path(tmp) / "data", Path(f"{base}:data"))
        ranked = {strategy: rank_recursion(source, None, recursion, COUNT, strategy,
                                           dict(WEIGHTS), DIVERSITY, seed)
                  for strategy in ("score", "random")}
        for strategy, r in ranked.items():
            path = suggestion_csv(seed, strategy)
            write_text(path, csv_text(r.table))
            written[strategy] = path
        for parts in ABLATED if ablations else ():
            weights = {**WEIGHTS, **dict.fromkeys(parts, 0.0)}
            r = rank_recursion(source, None, recursion, COUNT, "score", weights, DIVERSITY, seed)
            path = suggestion_csv(seed, "score", parts)
            write_text(path, csv_text(r.table))
            written[f"score without {' and '.join(parts)}"] = path
        if typical:
            r = rank_recursion(source, None, recursion, COUNT, "score", dict(TYPICAL), DIVERSITY,
                               seed, per_category=True)
            path = suggestion_csv(seed, "typical")
            write_text(path, csv_text(r.table))
            written["typical, per category"] = path
        if figure:
            left = sheet(ranked["score"], SHOWN, f"{base} {recursion}: pph suggest's top {SHOWN}",
                         FIGURE_COLUMNS)
            right = sheet(ranked["random"], SHOWN, f"{base} {recursion}: {SHOWN} drawn at random",
                          FIGURE_COLUMNS)
            write_bytes(FIGURE, encode_png(side_by_side(left, right)))
            written["figure"] = FIGURE
    return written
