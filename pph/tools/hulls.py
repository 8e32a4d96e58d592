"""``pph hulls check|export``: validate and print hull sets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.hulls import BUILTIN_HULL_SETS, HullError, check_hulls, dump_hulls, load_hulls
from pipeline.hulls.templates import builtin_templates, load_templates
from pph.options import user_errors

app = typer.Typer(help="Piecewise planar hull sets: validate and export.", no_args_is_help=True)


@app.command("check")
@user_errors
def check(
    file: Annotated[
        Path | None, typer.Argument(help="hull file; default: every built-in set")
    ] = None,
    templates: Annotated[
        Path | None,
        typer.Option(help="JSON templates {category: {keypoint: [x,y,z]}} for the 3D checks"),
    ] = None,
) -> None:
    """Exit 0 with a summary, or 2 with one line per violation (category, plane, keypoint)."""
    sources = [str(file)] if file is not None else list(BUILTIN_HULL_SETS)
    failed = False
    for source in sources:
        try:
            hulls = load_hulls(source)
        except HullError as exc:
            # a file that breaks the format or the hull rules (invalid YAML included) lists its
            # violations; one that is not there at all is an error, not a violation
            violations = getattr(exc, "violations", None)
            for line in violations or [str(exc)]:
                typer.echo(f"{'violation' if violations else 'error'}: {line}", err=True)
            failed = True
            continue
        temps = builtin_templates(hulls)
        if templates is not None:
            temps.update(load_templates(templates, hulls))
        report = check_hulls(hulls, temps)
        for line in report.violations:
            typer.echo(f"violation: {hulls.name}: {line}", err=True)
        failed |= not report.ok
        worst = max(report.planes, key=lambda p: p.nonplanarity_max, default=None)
        typer.echo(
            f"{hulls.name}: {len(hulls.categories)} categories, {hulls.num_keypoints} keypoints, "
            f"{hulls.num_planes} planes, {hulls.num_classes} segmentation classes; "
            f"3D-checked: {', '.join(report.checked) or 'none'}"
            + (f"; structure only: {', '.join(report.unchecked)}" if report.unchecked else "")
            + ("" if report.ok else f"; {len(report.violations)} violation(s)")
        )
        for cname, cat in hulls.categories.items():
            planes = [p for p in report.planes if p.category == cname]
            nonplan = (
                f", max non-planarity {max(p.nonplanarity_max for p in planes):.2%}"
                if planes
                else ""
            )
            typer.echo(
                f"  {cname}: {cat.num_keypoints} keypoints, {cat.num_planes} planes"
                f" ({', '.join(cat.plane_names)}){nonplan}"
            )
        if worst is not None:
            typer.echo(
                f"  least planar: {worst.category}/{worst.plane} "
                f"(RMS {worst.nonplanarity_rms:.2%}, max {worst.nonplanarity_max:.2%} of diameter)"
            )
    if failed:
        raise typer.Exit(code=2)


@app.command("export")
@user_errors
def export(
    name: Annotated[str, typer.Argument(help=f"one of {', '.join(BUILTIN_HULL_SETS)}")],
) -> None:
    """Print a built-in hull set in the hull file format."""
    if name not in BUILTIN_HULL_SETS:
        raise HullError(
            f"{name}: not a built-in hull set (built-ins: {', '.join(BUILTIN_HULL_SETS)})"
        )
    typer.echo(dump_hulls(load_hulls(name)), nl=False)
