"""`regime report` and `regime reproduce`: the paper's matrices run, their tables and figures
built, and the paper's tables and claims set beside ours.

Listing the commands imports this module, so it imports only typer, the CLI's helpers and
the plugin's matrix list; each command imports the rest when it runs.
"""

from __future__ import annotations

import os
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from regime import load_registry
from regime.cli import (
    EPISODE_BUDGET,
    AddressOption,
    BudgetOption,
    ExecutorName,
    ExecutorOption,
    UserError,
    YesOption,
    budget,
    build_listed,
    err,
    fail,
    load_matrices,
    matrix_set,
    measured_cost,
    open_store,
    out,
    report_failures,
    run_with_progress,
    store_matrix_latency,
)

from .matrices import EXPERIMENTS, FULL_SET, REDUCED, REDUCED_SET


class Scale(StrEnum):
    full = "full"
    reduced = "reduced"


# each scale is a matrix set this plugin registers (regime_register_matrices)
SETS = {Scale.full: FULL_SET, Scale.reduced: REDUCED_SET}

ScaleOption = Annotated[Scale, typer.Option(
    "--scale", help="full: experiments/paper-*.yaml, the paper's protocols; reduced: "
    "experiments/reduced/paper-*-r.yaml, every method, seed and transition at a scale that "
    "runs in about 2.5 h on 2 cores (docs/cost.md).")]


def reproduce(
    matrices: Annotated[list[Path] | None, typer.Argument(help="Default: experiments/paper-*.")]
    = None,
    db: Annotated[Path, typer.Option(help="Results database.")] = Path("results.db"),
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 1,
    out_dir: Annotated[Path, typer.Option("--out", help="Tables and figures go here.")]
    = Path("paper"),
    latency_steps: Annotated[int, typer.Option(min=10, help="Steps per latency benchmark.")]
    = 500,
    yes: YesOption = False,
    max_episodes: BudgetOption = EPISODE_BUDGET,
    executor: ExecutorOption = ExecutorName.local,
    address: AddressOption = None,
    scale: ScaleOption = Scale.full,
) -> None:
    """Run the matrices, then build each table and figure a matrix lists (`tables:`,
    `figures:`) from that matrix's cells alone, into OUT/MATRIX/tables and OUT/MATRIX/figures.
    A matrix that lists the `inference` table gets its detectors' latency benchmark (as the
    matrix configures them), stored in the db, first. Exit code 1 when some cells failed
    (the rest is stored and reported) or a listed table or figure could not be built."""
    if matrices and scale != Scale.full:
        fail("--scale: chooses the paper matrices; expected no MATRICES with it")
    registry = load_registry()
    paths = matrices or matrix_set(registry, SETS[scale], "--scale")
    specs = [spec for _, spec in load_matrices(paths, registry, budget(yes, max_episodes))]
    failed = False
    for path in paths:
        summary = run_with_progress(path, db, workers, registry, budget(yes, max_episodes),
                                    executor.value, address)
        out.print(f"{path.name}: {summary.episodes_run} episodes run, "
                  f"{summary.episodes_skipped} already stored")
        failed = report_failures(summary) or failed
    store = open_store(db)  # writes the latency benchmarks
    for spec in specs:
        if any(t.name == "inference" for t in spec.tables):
            store_matrix_latency(store, registry, spec, latency_steps)
            out.print(f"{spec.name}: latency benchmark of "
                      f"{len({d.key for d in spec.detectors})} detectors stored")
    missing = [line for spec in specs for line in build_listed(store, registry, spec, out_dir)]
    if missing:
        fail(missing, code=1)
    if failed:
        raise typer.Exit(1)


def _sources(specs: list[str], known: list[str]) -> dict[str, Any]:
    """--matrix PAPER=STORED[:CONDITION] options; a malformed one is a UserError."""
    from .report import Source

    sources = {}
    for spec in specs:
        name, sep, stored = spec.partition("=")
        matrix, _, condition = stored.partition(":")
        if not sep or not matrix or name not in known:
            raise UserError(f"--matrix: expected PAPER=STORED[:CONDITION] with PAPER one of "
                            f"{', '.join(known)}; got {spec!r}")
        sources[name] = Source(matrix, condition or None)
    return sources


def report(
    db: Annotated[Path, typer.Option(help="Results database.")] = Path("results.db"),
    out_path: Annotated[Path, typer.Option("--out", help="Markdown report.")]
    = Path("REPRODUCTION.md"),
    html: Annotated[Path, typer.Option("--html", help="The same as one HTML page.")]
    = Path("REPRODUCTION.html"),
    matrix: Annotated[list[str] | None, typer.Option(
        "--matrix", help="PAPER=STORED[:CONDITION]: read a paper matrix's tables from another "
        "stored matrix (and one of its conditions). Repeatable.")] = None,
    scale: Annotated[Scale, typer.Option(
        "--scale", help="reduced: read each paper matrix from its reduced copy "
        "(paper-main from paper-main-r, ...), unless --matrix names another.")] = Scale.full,
    figures: Annotated[Path | None, typer.Option(
        "--figures", help="Folder the figures go to, which the Markdown links (the HTML "
        "inlines them). Default: reproduction/ beside --out.")] = None,
    show: Annotated[bool, typer.Option("--open", help="Open the HTML in a browser.")] = False,
) -> None:
    """Write the paper's tables and figures beside ours, the scale run at and a verdict per
    claim."""
    from regime import results

    from . import report as rep
    from .claims import load_claims
    from .paper import DataError, load_paper

    try:
        paper = load_paper()
        claims = load_claims()
        defaults = [f"{name}={name}{REDUCED}" for name in paper.protocols
                    if scale == Scale.reduced]
        sources = _sources(defaults + (matrix or []), list(paper.protocols))
    except DataError as exc:
        fail(exc.problems)
    except UserError as exc:
        fail(str(exc))
    store = open_store(db, create=False)
    for path, option in ((out_path, "--out"), (html, "--html")):
        if not path.parent.is_dir():
            fail(f"{option}: {path.parent} is not a folder")
    registry = load_registry()
    stored = {run.matrix for run in results.load_runs(store.db)}
    if not sources and not stored & set(paper.protocols) and \
            {f"{name}{REDUCED}" for name in paper.protocols} & stored:
        err.print(f"{db} holds no full-size paper matrix but their reduced copies: "
                  "`regime report --scale reduced` reads those", markup=False, soft_wrap=True)
    folder = figures if figures is not None else out_path.parent / "reproduction"
    link = Path(os.path.relpath(folder.resolve(), out_path.parent.resolve())).as_posix()
    try:
        blocks = rep.build(store.db, registry, paper, claims, sources, db_name=str(db),
                           full_cost=_full_cost(store.db, registry) if sources else None,
                           figures=folder, link=link, matrix_files=_matrix_files())
        markdown, page = rep.render(blocks)
        rep.write_atomic({out_path: markdown, html: page})
    except OSError as exc:
        fail(f"{exc.filename or out_path}: cannot write: {exc.strerror}")
    out.print(f"{out_path}, {html}, figures in {folder}")
    if show:
        import webbrowser

        webbrowser.open(html.resolve().as_uri())


def _matrix_files() -> dict[str, str]:
    """Each shipped matrix's YAML by matrix name (files are named after their matrix), as a
    path from the repository root, for the commands the report names."""
    return {p.stem: p.relative_to(EXPERIMENTS.parent).as_posix()
            for p in sorted(EXPERIMENTS.rglob("*.yaml"))}


def _full_cost(db: Any, registry: Any, workers: int = 2) -> dict[str, Any] | None:
    """What the paper's full-size matrices would cost on one machine with `workers`, priced
    from the times `db` stores (`regime bench cost --db DB --machines 1`); None without
    stored times."""
    paths = matrix_set(registry, FULL_SET, "--scale")
    cost = measured_cost(db, registry, paths, workers)
    if cost is None:
        return None
    return {"workers": workers, "wall_h": cost[f"wall_h_{workers}w"],
            "test_cpu_h": cost["test_cpu_h"], "data_cpu_h": cost["data_cpu_h"],
            "fit_cpu_h": cost["fit_cpu_h"], "unmeasured": cost["unmeasured"],
            "matrices": [p.name for p in paths]}
