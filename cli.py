"""The `regime` command line: run matrices, query tables and figures, list plugins, benchmark.

User mistakes (a bad matrix, an unknown table, a missing database) print one line per
problem on stderr and exit with code 2; they never show a traceback.
"""

from __future__ import annotations

import json
import sqlite3
import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table as RichTable

app = typer.Typer(
    help="Detect a collaborating agent's regime switches and measure what detection does "
    "to safety.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
bench_app = typer.Typer(help="Benchmarks that print their figures.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")

# Wide tables stay whole when piped (rich would wrap them at 80 columns).
out = Console(width=None if sys.stdout.isatty() else 200)
err = Console(stderr=True)
EPISODE_BUDGET = 10**6  # regime.core.matrix.EPISODE_BUDGET (not imported: keeps --help fast)


class UserError(Exception):
    """A problem the user can fix; each line is printed as is."""


def fail(lines: list[str] | str, code: int = 2) -> None:
    for line in [lines] if isinstance(lines, str) else lines:
        err.print(line, markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _registry():
    from regime.core.registry import load_registry

    return load_registry()


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=err,
        transient=False,
    )


def _budget(yes: bool, max_episodes: int) -> int | None:
    return None if yes else max_episodes


YesOption = Annotated[bool, typer.Option("--yes", help="Run a matrix over the episode budget.")]
BudgetOption = Annotated[int, typer.Option(
    "--max-episodes", min=1, help="Refuse a matrix that would run more episodes (test and "
    "open-loop) than this, unless --yes.")]


class ExecutorName(StrEnum):
    local = "local"
    ray = "ray"


ExecutorOption = Annotated[ExecutorName, typer.Option(
    "--executor", help="local: --workers processes here; ray: tasks on a Ray cluster.")]
AddressOption = Annotated[str | None, typer.Option(
    "--address", help="Ray cluster: auto (the one this machine belongs to) or HOST:PORT; "
    "default: the running one, else a new local one.")]


def _run_one(
    matrix: Path, db: Path | None, workers: int, registry: Any, max_episodes: int | None,
    executor: str = "local", address: str | None = None,
) -> Any:
    """run_matrix with progress bars; user errors become one-line messages and exit 2."""
    from regime.core.matrix import MatrixError
    from regime.core.registry import PluginError
    from regime.core.runner import RunError, run_matrix
    from regime.core.store import StoreError

    try:
        with _progress() as progress:
            return run_matrix(matrix, db, workers, registry, progress, " ".join(sys.argv),
                              max_episodes=max_episodes, executor=executor, address=address)
    except MatrixError as exc:
        fail(exc.problems)
    except PluginError as exc:
        fail(f"{matrix}: {exc}")
    except (StoreError, RunError) as exc:  # names the db file / the option
        fail(str(exc))


def _report_failures(summary: Any) -> bool:
    """Print a run's failed cells on stderr; True when there were any."""
    if not summary.failed:
        return False
    err.print(f"{len(summary.failed)} of {summary.cells} cells failed (every other cell is "
              "stored; run again to retry them; tracebacks are in the db's failures table):",
              markup=False, highlight=False, soft_wrap=True)
    for failure in summary.failed:
        err.print(f"  {failure.describe()}", markup=False, highlight=False, soft_wrap=True)
    return True


@app.command()
def run(
    matrix: Annotated[Path, typer.Argument(help="Experiment matrix (YAML).")],
    db: Annotated[Path | None, typer.Option(help="Results db (default: the matrix's).")] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 1,
    table: Annotated[str | None, typer.Option(help="Print this table when done.")] = None,
    yes: YesOption = False,
    max_episodes: BudgetOption = EPISODE_BUDGET,
    executor: ExecutorOption = ExecutorName.local,
    address: AddressOption = None,
) -> None:
    """Run every cell of MATRIX (skipping stored work) and store the results. Exit code 1
    when some cells failed (the others are stored)."""
    summary = _run_one(matrix, db, workers, _registry(), _budget(yes, max_episodes),
                       executor.value, address)
    out.print(
        f"run {summary.run_id}: {summary.cells} cells, {summary.episodes_run} episodes run, "
        f"{summary.episodes_skipped} already stored -> {summary.db}"
    )
    if table:
        _print_table(summary.db, table, summary.matrix.tolerances[0], False, "rich",
                     summary.matrix.name)
    if _report_failures(summary):
        raise typer.Exit(1)


@app.command()
def validate(
    matrix: Annotated[Path, typer.Argument(help="Experiment matrix (YAML).")],
    yes: YesOption = False,
    max_episodes: BudgetOption = EPISODE_BUDGET,
) -> None:
    """Check MATRIX and the plugins it names without running anything."""
    from regime.core.matrix import MatrixError, expand, load_matrix

    registry = _registry()
    try:
        spec = load_matrix(matrix, registry, _budget(yes, max_episodes))
        cells = expand(spec, registry)
    except MatrixError as exc:
        fail(exc.problems)
    episodes = sum(c.episodes for c in cells)
    out.print(f"{matrix}: ok, {len(cells)} cells, {episodes} test episodes")


class Format(StrEnum):
    rich = "rich"
    markdown = "markdown"
    csv = "csv"
    latex = "latex"
    json = "json"


def _print_table(db: Path, name: str, tolerance: int, ci: bool, fmt: str, matrix: str | None):
    from regime.core import tables
    from regime.core.registry import PluginError
    from regime.core.store import Store, StoreError, describe_error

    try:
        store = Store.open(db, create=False)
    except StoreError as exc:
        fail(str(exc))
    try:
        builder = _registry().get("table", name)
    except PluginError as exc:
        fail(f"--table: {exc}")
    try:
        result = builder(store.db, tolerance=tolerance, ci=ci, matrix=matrix)
    except tables.EmptyResult as exc:
        fail(f"{db}: {exc}")
    except sqlite3.DatabaseError as exc:  # e.g. a corrupted page met while querying
        fail(f"{db}: {describe_error(exc)}")
    if fmt == "rich":
        out.print(tables.render_rich(result))
    else:
        print(tables.render(result, fmt))


@app.command()
def table(
    db: Annotated[Path, typer.Option(help="Results database.")] = Path("results.db"),
    tolerance: Annotated[int, typer.Option(min=0, help="Hard-detection window +-K steps.")] = 3,
    table: Annotated[str, typer.Option("--table", help="Table name.")] = "perseed",
    format: Annotated[Format, typer.Option("--format", help="Output format.")] = Format.rich,
    latex: Annotated[bool, typer.Option("--latex", help="Same as --format latex.")] = False,
    ci: Annotated[bool, typer.Option(help="Show bootstrap 95% confidence intervals.")] = False,
    matrix: Annotated[str | None, typer.Option(help="Only this matrix's cells.")] = None,
) -> None:
    """Query stored results into one of the paper's tables (recomputed at any tolerance)."""
    _print_table(db, table, tolerance, ci, "latex" if latex else format.value, matrix)


@app.command()
def plot(
    name: Annotated[str, typer.Argument(help="Figure name (see `regime plugins`).")],
    out_dir: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("figures"),
    db: Annotated[Path, typer.Option(help="Results database.")] = Path("results.db"),
    tolerance: Annotated[int, typer.Option(min=0)] = 3,
) -> None:
    """Draw one of the paper's figures from stored results (PNG and PDF)."""
    from regime.core import tables
    from regime.core.registry import PluginError
    from regime.core.store import Store, StoreError, describe_error

    try:
        builder = _registry().get("plot", name)
    except PluginError as exc:
        fail(f"plot: {exc}")
    try:
        store = Store.open(db, create=False)
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = builder(store.db, out_dir, tolerance=tolerance)
    except StoreError as exc:
        fail(str(exc))
    except tables.EmptyResult as exc:
        fail(f"{db}: {exc}")
    except sqlite3.DatabaseError as exc:
        fail(f"{db}: {describe_error(exc)}")
    for path in paths:
        out.print(str(path))


PAPER_MATRICES = ["paper-main.yaml", "paper-extended.yaml", "paper-overcooked.yaml",
                  "paper-ablation.yaml"]


@app.command()
def reproduce(
    matrices: Annotated[list[Path] | None, typer.Argument(help="Default: experiments/paper-*.")]
    = None,
    db: Annotated[Path, typer.Option(help="Results database.")] = Path("results.db"),
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 1,
    out_dir: Annotated[Path, typer.Option("--out", help="Tables and figures go here.")]
    = Path("paper"),
    yes: YesOption = False,
    max_episodes: BudgetOption = EPISODE_BUDGET,
    executor: ExecutorOption = ExecutorName.local,
    address: AddressOption = None,
) -> None:
    """Run the paper's matrices, then write every table (markdown, LaTeX) and figure. Exit
    code 1 when some cells failed (the rest is stored and reported)."""
    from regime.core import tables
    from regime.core.matrix import MatrixError, load_matrix
    from regime.core.store import Store

    root = Path(__file__).resolve().parent / "experiments"
    paths = matrices or [root / name for name in PAPER_MATRICES]
    registry = _registry()
    problems = []
    for path in paths:  # validate every matrix before running any
        try:
            load_matrix(path, registry, _budget(yes, max_episodes))
        except MatrixError as exc:
            problems += exc.problems
    if problems:
        fail(problems)
    failed = False
    for path in paths:
        summary = _run_one(path, db, workers, registry, _budget(yes, max_episodes),
                           executor.value, address)
        out.print(f"{path.name}: {summary.episodes_run} episodes run, "
                  f"{summary.episodes_skipped} already stored")
        failed = _report_failures(summary) or failed
    store = Store.open(db, create=False)
    (out_dir / "tables").mkdir(parents=True, exist_ok=True)
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    for name in sorted(registry.names("table")):
        for tolerance in (3, 5) if name == "perseed" else (3,):
            stem = f"{name}-{tolerance}" if name == "perseed" else name
            try:
                result = registry.get("table", name)(store.db, tolerance=tolerance, ci=True)
            except tables.EmptyResult as exc:
                out.print(f"table {stem}: skipped ({exc})")
                continue
            for fmt, ext in (("markdown", "md"), ("latex", "tex")):
                (out_dir / "tables" / f"{stem}.{ext}").write_text(tables.render(result, fmt))
            out.print(f"table {stem}: {out_dir / 'tables'}/{stem}.md, .tex")
    for name in sorted(registry.names("plot")):
        try:
            for written in registry.get("plot", name)(store.db, out_dir / "figures", tolerance=3):
                out.print(f"figure {name}: {written}")
        except tables.EmptyResult as exc:
            out.print(f"figure {name}: skipped ({exc})")
    if failed:
        raise typer.Exit(1)


@app.command()
def plugins(
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """List every plugin component by kind and name, with its provider and status."""
    rows = _registry().rows()
    if as_json:
        print(json.dumps(rows, indent=2))
        return
    grid = RichTable(title="regime plugins")
    for column in ("kind", "name", "provider", "plugin", "status"):
        grid.add_column(column)
    for row in rows:
        status = row["status"]
        style = "green" if status == "ok" else "red"
        grid.add_row(row["kind"], row["name"], row["provider"], row["plugin"],
                     f"[{style}]{status}[/{style}]")
    out.print(grid)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}"
    text = str(value)
    return text.splitlines()[0][:60] if text else text


def _print_figures(
    rows: list[dict[str, Any]], fmt: str, title: str, columns: list[str] | None = None
) -> None:
    if fmt == "json":
        print(json.dumps(rows, indent=2))
        return
    grid = RichTable(title=title)
    columns = columns or list(dict.fromkeys(k for r in rows for k in r))
    for column in columns:
        grid.add_column(column, overflow="fold")
    for row in rows:
        grid.add_row(*[_cell(row.get(c)) for c in columns])
    out.print(grid)


@bench_app.command("env")
def bench_env(
    domain: Annotated[str, typer.Option(help="Domain plugin name.")] = "maniskill",
    steps: Annotated[int, typer.Option(min=10)] = 400,
    format: Annotated[str, typer.Option("--format")] = "rich",
) -> None:
    """Episode-loop steps/s against the raw simulator, side by side."""
    from regime.core.registry import PluginError

    try:
        cls = _registry().get("domain", domain)
    except PluginError as exc:
        fail(f"--domain: {exc}")
    if not hasattr(cls, "bench"):
        fail(f"--domain: domain {domain!r} has no benchmark")
    figures = cls.bench(steps=steps)
    _print_figures([{"domain": domain, **figures}], format, f"bench env: {domain}")


@bench_app.command("latency")
def bench_latency(
    detectors: Annotated[list[str] | None, typer.Option("--detector", help="Repeatable.")] = None,
    domain: Annotated[str, typer.Option(help="Domain whose shapes to use.")] = "maniskill",
    steps: Annotated[int, typer.Option(min=10)] = 500,
    format: Annotated[str, typer.Option("--format")] = "rich",
    db: Annotated[Path | None, typer.Option(help="Also store the figures here.")] = None,
) -> None:
    """Per-step latency (mean, P99) at batch 1 for each detector: the inference table."""
    from regime.core import bench
    from regime.core.store import Store, StoreError

    registry = _registry()
    names = detectors or sorted(registry.names("detector"))
    try:
        store = Store.open(db) if db is not None else None  # a bad db fails before the bench
    except StoreError as exc:
        fail(str(exc))
    rows = bench.latency(registry, names, domain, steps)
    if store is not None:
        import socket

        try:
            store.write_benchmarks(
                {"kind": "latency", "name": r["detector"], "host": socket.gethostname(),
                 "params": r.get("params"), "mean_ms": r.get("mean_ms"),
                 "p99_ms": r.get("p99_ms"), "mode": r.get("mode"), "figures": json.dumps(r)}
                for r in rows
            )
        except StoreError as exc:
            fail(str(exc))
    _print_figures(rows, format, f"bench latency ({domain} shapes, batch 1, one thread)",
                   ["detector", "mode", "params", "mean_ms", "p99_ms", "budget_pct",
                    "window_speedup", "error"])


@bench_app.command("cost")
def bench_cost(
    matrices: Annotated[list[Path] | None, typer.Argument(help="Default: experiments/paper-*.")]
    = None,
    db: Annotated[Path, typer.Option(help="Results db whose times price the work.")]
    = Path("results.db"),
    machines: Annotated[list[int] | None, typer.Option("--machines", min=1,
                                                       help="Repeatable.")] = None,
    cores: Annotated[int, typer.Option(min=1, help="Worker cores per machine.")] = 2,
    format: Annotated[str, typer.Option("--format")] = "rich",
) -> None:
    """Estimate what running MATRICES costs on N machines, from the per-step and per-fit
    times stored in DB (an estimate: see regime.core.cost)."""
    from regime.core.cost import estimate, measured_prices, wall_hours
    from regime.core.matrix import MatrixError, load_matrix
    from regime.core.store import Store, StoreError

    registry = _registry()
    root = Path(__file__).resolve().parent / "experiments"
    try:
        prices = measured_prices(Store.open(db, create=False).db)
        specs = [(p, load_matrix(p, registry, None))
                 for p in matrices or [root / name for name in PAPER_MATRICES]]
    except StoreError as exc:
        fail(str(exc))
    except MatrixError as exc:
        fail(exc.problems)
    rows, total = [], {"test_s": 0.0, "data_s": 0.0, "fit_s": 0.0, "longest_fit_s": 0.0}
    for path, matrix in specs:
        cost = estimate(matrix, registry, prices)
        for key in total:
            total[key] = max(total[key], cost[key]) if key == "longest_fit_s" else \
                total[key] + cost[key]
        rows.append((path.name, cost))
    rows.append(("all", {**total, "guessed": sorted({g for _, c in rows for g in c["guessed"]})}))
    out_rows = []
    for name, cost in rows:
        row = {"matrices": name, "test_cpu_h": cost["test_s"] / 3600,
               "data_cpu_h": cost["data_s"] / 3600, "fit_cpu_h": cost["fit_s"] / 3600,
               "longest_fit_h": cost["longest_fit_s"] / 3600}
        for n in machines or [1, 4, 16]:
            row[f"wall_h_{n}x{cores}"] = wall_hours(cost, n, cores)
        row["unmeasured"] = ", ".join(cost["guessed"])
        out_rows.append(row)
    _print_figures(out_rows, format, f"estimated cost (priced from {db}; an estimate)")


@bench_app.command("train")
def bench_train(
    format: Annotated[str, typer.Option("--format")] = "rich",
) -> None:
    """Training throughput (windows/s): chunked scan against a naive per-step loop."""
    from regime.core import bench

    rows = bench.train_throughput(_registry())
    _print_figures(rows if isinstance(rows, list) else [rows], format, "bench train")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
