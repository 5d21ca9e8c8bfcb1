"""The `regime` command line: run matrices, query tables and figures, list plugins, benchmark.

User mistakes (a bad matrix, an unknown table, a missing database) print one line per
problem on stderr and exit with code 2; they never show a traceback.
"""

from __future__ import annotations

import json
import os
import sqlite3
import sys
import threading
import time
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table as RichTable
from typer.core import TyperGroup


class CommandGroup(TyperGroup):
    """The core commands of this module, then those plugins register
    (`regime_register_commands`): loaded only for a name that is no core command's and for
    --help, from this invocation's registry. A command that does not load, or takes a core
    command's name, is left out with the cause as its status (`regime plugins`); every other
    command works."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._registry: Any = None
        self._plugin_commands: dict[str, Any] | None = None

    @property
    def registry(self) -> Any:
        if self._registry is None:
            self._registry = _registry()
        return self._registry

    def plugin_commands(self) -> dict[str, Any]:
        if self._plugin_commands is None:
            self._plugin_commands = _load_commands(self.registry, set(self.commands))
        return self._plugin_commands

    def list_commands(self, ctx: Any) -> list[str]:
        return [*super().list_commands(ctx), *sorted(self.plugin_commands())]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        command = super().get_command(ctx, cmd_name) or self.plugin_commands().get(cmd_name)
        if command is None and cmd_name in self.registry.names("command"):
            broken = self.registry.component("command", cmd_name)
            fail(f"command {cmd_name!r} from {broken.source}: {broken.status}")
        return command


def _load_commands(registry: Any, core: set[str]) -> dict[str, Any]:
    """The click command of every registered command that loads, by name; why one does not
    becomes its status."""
    from regime.core.registry import PluginError

    commands = {}
    for name in registry.names("command"):
        component = registry.component("command", name)
        if name in core:
            component.status = f"error: {name!r} is the name of a core command"
            continue
        try:
            target = component.load()
            if isinstance(target, typer.Typer):  # a group: regime NAME COMMAND
                command = typer.main.get_group(target)
            else:  # a function: one command
                single = typer.Typer(add_completion=False, rich_markup_mode=MARKUP)
                single.command(name)(target)
                command = typer.main.get_command(single)
        except PluginError:
            continue  # the component's status says why
        except Exception as exc:  # not something typer makes a command of
            component.status = f"error: not a command: {type(exc).__name__}: {exc}"
            continue
        command.name = name
        commands[name] = command
    return commands


# markdown: a docstring's single line breaks are not the help text's (the rich mode keeps them
# in command lists, breaking sentences mid-line), and `code` renders as code
MARKUP = "markdown"
app = typer.Typer(
    cls=CommandGroup,
    rich_markup_mode=MARKUP,
    help="Detect a collaborating agent's regime switches and measure what detection does "
    "to safety.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
bench_app = typer.Typer(help="Benchmarks that print their figures.", no_args_is_help=True,
                        rich_markup_mode=MARKUP)
app.add_typer(bench_app, name="bench")
docs_app = typer.Typer(help="Reference docs generated from the code.", no_args_is_help=True,
                       rich_markup_mode=MARKUP)
app.add_typer(docs_app, name="docs")
new_app = typer.Typer(help="Start a plugin package that installs and passes its tests.",
                      no_args_is_help=True, rich_markup_mode=MARKUP)
app.add_typer(new_app, name="new")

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


PROGRESS_EVERY_S = 30.0  # plain progress lines off a terminal ($REGIME_PROGRESS_EVERY)


def _progress() -> Any:
    """Progress bars on a terminal; elsewhere (logs, nohup, CI) periodic plain lines."""
    if not err.is_terminal:
        every = os.environ.get("REGIME_PROGRESS_EVERY", "")
        try:
            seconds = float(every) if every else PROGRESS_EVERY_S
        except ValueError:
            fail(f"REGIME_PROGRESS_EVERY: expected seconds between progress lines; got {every!r}")
        return PlainProgress(seconds if seconds > 0 else PROGRESS_EVERY_S)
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


def _clock(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class PlainProgress:
    """The runner's progress as one plain line on stderr every `every` seconds, and a last one
    when the run ends: each stage's done / total, the episode rate and the episodes' ETA at
    that rate, and the fits in progress with their epochs. Same interface as rich's
    Progress (add_task, update, advance)."""

    def __init__(self, every: float) -> None:
        self.every = every
        self.tasks: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.started = time.monotonic()
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self) -> PlainProgress:
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop.set()
        self.thread.join()
        if self.tasks:
            self._line()

    def add_task(self, description: str, total: int | None = None) -> int:
        with self.lock:
            self.tasks.append({"name": description.strip(), "done": 0, "total": total,
                               "sub": description.startswith(" ")})
            return len(self.tasks) - 1

    def update(self, task_id: int, completed: int | None = None, total: int | None = None
               ) -> None:
        with self.lock:
            if completed is not None:
                self.tasks[task_id]["done"] = completed
            if total is not None:
                self.tasks[task_id]["total"] = total

    def advance(self, task_id: int, n: int = 1) -> None:
        with self.lock:
            task = self.tasks[task_id]
            task.setdefault("since", time.monotonic())  # the rate counts from the first one
            task["done"] += n

    def _loop(self) -> None:
        while not self.stop.wait(self.every):
            if self.tasks:
                self._line()

    def _line(self) -> None:
        elapsed = time.monotonic() - self.started
        parts, fits = [], []
        with self.lock:
            for task in self.tasks:
                done, total = task["done"], task["total"]
                if task["sub"]:  # one fit's epochs: shown while it runs
                    if total and done < total:
                        fits.append(f"{task['name']} {done}/{total}")
                    continue
                text = f"{task['name']} {done}/{total}"
                span = time.monotonic() - task.get("since", time.monotonic())
                if task["name"] == "episodes" and done > 1 and span > 0:
                    rate = (done - 1) / span
                    text += f" ({rate:.2f}/s, eta {_clock(max(total - done, 0) / rate)})"
                parts.append(text)
        line = f"[{_clock(elapsed)}] " + " | ".join(parts)
        if fits:
            line += " | fitting: " + ", ".join(fits)
        print(line, file=sys.stderr, flush=True)


def budget(yes: bool, max_episodes: int) -> int | None:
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
SetOption = Annotated[list[str] | None, typer.Option(
    "--set", help="PATH=VALUE: change the matrix file's value at PATH before it is validated, "
    "e.g. seeds=[0], training.epochs=5, 'detectors\\[ua-tom].params.lr=1e-4' (a list entry by "
    "label or index; VALUE is YAML). Repeatable, applied in order.")]
AddressOption = Annotated[str | None, typer.Option(
    "--address", help="Ray cluster: auto (the one this machine belongs to) or HOST:PORT; "
    "default: the running one, else a new local one.")]


def run_with_progress(
    matrix: Path, db: Path | None, workers: int, registry: Any, max_episodes: int | None,
    executor: str = "local", address: str | None = None, overrides: list[str] | None = None,
) -> Any:
    """run_matrix with progress bars; user errors become one-line messages and exit 2."""
    from regime.core.matrix import MatrixError
    from regime.core.registry import PluginError
    from regime.core.runner import RunError, run_matrix
    from regime.core.store import StoreError

    try:
        with _progress() as progress:
            return run_matrix(matrix, db, workers, registry, progress, " ".join(sys.argv),
                              max_episodes=max_episodes, executor=executor, address=address,
                              overrides=overrides or [])
    except MatrixError as exc:
        fail(exc.problems)
    except PluginError as exc:
        fail(f"{matrix}: {exc}")
    except (StoreError, RunError) as exc:  # names the db file / the option
        fail(str(exc))


def report_failures(summary: Any) -> bool:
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
    profile: Annotated[bool, typer.Option(
        "--profile", help="Then print where the time went, per stage and detector.")] = False,
    overrides: SetOption = None,
) -> None:
    """Run every cell of MATRIX (skipping stored work) and store the results. Exit code 1
    when some cells failed (the others are stored)."""
    registry = _registry()
    summary = run_with_progress(matrix, db, workers, registry, budget(yes, max_episodes),
                       executor.value, address, overrides)
    out.print(
        f"run {summary.run_id}: {summary.cells} cells, {summary.episodes_run} episodes run, "
        f"{summary.episodes_skipped} already stored -> {summary.db}"
    )
    if profile:
        from regime.core.benchmarks.speed import domain_floors

        _print_profile(summary.timings, workers, domain_floors(registry, summary.matrix),
                       f"profile of run {summary.run_id}")
    if table:
        _print_table(summary.db, table, summary.matrix.tolerances[0], False, "rich",
                     summary.matrix.name)
    if report_failures(summary):
        raise typer.Exit(1)


PROFILE_COLUMNS = ["stage", "domain", "detector", "tasks", "cached", "cpu_s", "wall_s",
                   "steps", "steps_per_s", "floor_pct", "epochs"]


def _print_profile(timings: list[Any], workers: int, floors: dict[str, float],
                   title: str) -> None:
    """Per stage, domain and detector: tasks, CPU seconds, steps/s and the share of the raw
    simulator floor; then the run's wall time, worker utilisation and cost over its floors."""
    from regime.core import profile

    _print_figures(profile.stage_rows(timings, floors), "rich",
                   f"{title} (floor_pct: share of the raw simulator's time)", PROFILE_COLUMNS)
    use = profile.utilisation(timings, workers)
    ratio = profile.floor_ratio(timings, workers, floors)
    line = (f"wall {use['wall_s']:.1f} s on {workers} worker(s), {use['task_wall_s']:.1f} s in "
            f"tasks, workers busy {use['busy_pct']}%")
    if ratio["ratio"] is not None:
        line += (f"; floors: raw simulator {ratio['sim_floor_s']:.1f} s + training loops "
                 f"{ratio['train_floor_s']:.1f} s; cost / floors = {ratio['ratio']:.2f}")
    out.print(line, markup=False, highlight=False)



def _builder_options(builder: Any, what: str, superseded: bool,
                     params: dict[str, Any]) -> dict[str, Any]:
    """Keyword arguments for a table or figure builder; an option it does not take is a
    one-line error."""
    import inspect

    options = {**params, **({"superseded": True} if superseded else {})}
    accepted = inspect.signature(builder).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in accepted.values()):
        for key in options:
            if key not in accepted:
                flag = "--all" if key == "superseded" else f"--param {key}"
                fail(f"{flag}: {what} takes no option {key!r}")
    return options


@app.command()
def validate(
    matrix: Annotated[Path, typer.Argument(help="Experiment matrix (YAML).")],
    yes: YesOption = False,
    max_episodes: BudgetOption = EPISODE_BUDGET,
    overrides: SetOption = None,
    show: Annotated[bool, typer.Option(
        "--print", help="Print the matrix with the --set overrides applied, as YAML (the "
        "summary line becomes its first comment).")] = False,
) -> None:
    """Check MATRIX and the plugins it names without running anything."""
    from regime.core.matrix import MatrixError, dump_yaml, expand, load_matrix, read_matrix

    registry = _registry()
    try:
        spec = load_matrix(matrix, registry, budget(yes, max_episodes), overrides or [])
        cells = expand(spec, registry)
    except MatrixError as exc:
        fail(exc.problems)
    episodes = sum(c.episodes for c in cells)
    summary = f"{matrix}: ok, {len(cells)} cells, {episodes} test episodes"
    if show:
        sys.stdout.write(f"# {summary}\n{dump_yaml(read_matrix(matrix, overrides or [])[0])}")
    else:
        out.print(summary)


class Format(StrEnum):
    rich = "rich"
    markdown = "markdown"
    csv = "csv"
    latex = "latex"
    json = "json"


def _print_table(db: Path, name: str, tolerance: int, ci: bool, fmt: str, matrix: str | None,
                 superseded: bool = False, params: dict[str, Any] | None = None):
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
    options = _builder_options(builder, f"table {name!r}", superseded, params or {})
    try:
        result = builder(store.db, tolerance=tolerance, ci=ci, matrix=matrix, **options)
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
    all_cells: Annotated[bool, typer.Option(
        "--all", help="Include superseded cells (each configuration is its own row).")] = False,
    param: Annotated[list[str] | None, typer.Option(
        help="KEY=VALUE option of the table, e.g. reference=\"Full UA-ToM\". Repeatable.")]
    = None,
) -> None:
    """Query stored results into one of the paper's tables (recomputed at any tolerance).

    By default a table shows the cells of every matrix's current definition (what its
    latest run expanded); --matrix shows one matrix's."""
    _print_table(db, table, tolerance, ci, "latex" if latex else format.value, matrix,
                 all_cells, _params(param))


@app.command()
def plot(
    name: Annotated[str, typer.Argument(help="Figure name (see `regime plugins`).")],
    out_dir: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("figures"),
    db: Annotated[Path, typer.Option(help="Results database.")] = Path("results.db"),
    tolerance: Annotated[int, typer.Option(min=0)] = 3,
    matrix: Annotated[str | None, typer.Option(help="Only this matrix's cells.")] = None,
    all_cells: Annotated[bool, typer.Option("--all", help="Include superseded cells.")] = False,
    param: Annotated[list[str] | None, typer.Option(help="KEY=VALUE option. Repeatable.")]
    = None,
) -> None:
    """Draw one of the paper's figures from stored results (PNG and PDF)."""
    from regime.core import tables
    from regime.core.registry import PluginError
    from regime.core.store import Store, StoreError, describe_error

    try:
        builder = _registry().get("plot", name)
    except PluginError as exc:
        fail(f"plot: {exc}")
    options = _builder_options(builder, f"figure {name!r}", all_cells, _params(param))
    try:
        store = Store.open(db, create=False)
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = builder(store.db, out_dir, tolerance=tolerance, matrix=matrix, **options)
    except StoreError as exc:
        fail(str(exc))
    except tables.EmptyResult as exc:
        fail(f"{db}: {exc}")
    except sqlite3.DatabaseError as exc:
        fail(f"{db}: {describe_error(exc)}")
    for path in paths:
        out.print(str(path))


def store_latency(store: Any, rows: list[dict[str, Any]], matrix: str | None) -> None:
    """Latency figures into the db's benchmarks, with the tree they were measured on."""
    import socket

    from regime.core.runner import git_state

    state = git_state()
    store.write_benchmarks(
        {"kind": "latency", "name": r["detector"], "host": socket.gethostname(),
         "params": r.get("params"), "mean_ms": r.get("mean_ms"), "p99_ms": r.get("p99_ms"),
         "mode": r.get("mode"), "figures": json.dumps(r), "matrix": matrix, **state}
        for r in rows
    )


def _experiments() -> Path:
    return Path(__file__).resolve().parent / "experiments"


# Helpers for commands, the core ones here and those plugins register
# (regime_register_commands; docs/plugins.md).


def open_store(db: Path, create: bool = True) -> Any:
    """The results db; one that cannot be opened is a one-line error, exit 2."""
    from regime.core.store import Store, StoreError

    try:
        return Store.open(db, create=create)
    except StoreError as exc:
        fail(str(exc))


MatrixSetOption = Annotated[str | None, typer.Option(
    "--matrix-set", help="A registered matrix set (`regime plugins`) instead of MATRICES. "
    "Default: the default matrix set.")]


def matrix_set(registry: Any, name: str | None = None, option: str = "--matrix-set"
               ) -> list[Path]:
    """The files of the matrix set `name` a plugin registers (`regime_register_matrices`),
    or of the default set; an unknown or broken set is a one-line error on `option`."""
    from regime.core.registry import PluginError

    name = name or _default_of(registry, "matrix-set", option)
    try:
        return [Path(p) for p in registry.get("matrix-set", name)]
    except PluginError as exc:
        fail(f"{option}: {exc}")


def _matrices_or_set(matrices: list[Path] | None, name: str | None, registry: Any
                     ) -> list[Path]:
    """A bench command's MATRICES, else the files of --matrix-set or the default set."""
    if matrices and name is not None:
        fail("--matrix-set: chooses the matrices; expected no MATRICES with it")
    return list(matrices) if matrices else matrix_set(registry, name)


def store_matrix_latency(store: Any, registry: Any, spec: Any, steps: int) -> None:
    """The per-step latency of the matrix's detectors, as it configures them (the
    `inference` table's figures), into the db's benchmarks."""
    from regime.core.benchmarks import speed as bench

    store_latency(store, bench.matrix_latency(registry, spec, steps), spec.name)


def build_listed(store: Any, registry: Any, spec: Any, out_dir: Path) -> list[str]:
    """Build each table and figure the matrix lists (`tables:`, `figures:`) from its cells
    alone, into OUT/MATRIX/tables (Markdown and LaTeX) and OUT/MATRIX/figures; one line for
    each that has nothing to show."""
    from regime.core import tables

    missing = []
    if not spec.tables and not spec.figures:
        out.print(f"{spec.name}: lists no tables or figures")
    for entry in spec.tables:
        builder = registry.get("table", entry.name)
        tolerances = entry.tolerances or spec.tolerances[:1]
        folder = out_dir / spec.name / "tables"
        folder.mkdir(parents=True, exist_ok=True)
        for tolerance in tolerances:
            stem = entry.name if len(tolerances) == 1 else f"{entry.name}-{tolerance}"
            try:
                result = builder(store.db, tolerance=tolerance, ci=True, matrix=spec.name,
                                 **entry.params)
            except tables.EmptyResult as exc:
                missing.append(f"{spec.name}: table {stem}: {exc}")
                continue
            for fmt, ext in (("markdown", "md"), ("latex", "tex")):
                (folder / f"{stem}.{ext}").write_text(tables.render(result, fmt))
            out.print(f"{spec.name}: table {stem} -> {folder}/{stem}.md, .tex")
    for entry in spec.figures:
        builder = registry.get("plot", entry.name)
        tolerances = entry.tolerances or spec.tolerances[:1]
        for tolerance in tolerances:
            folder = out_dir / spec.name / "figures"
            if len(tolerances) > 1:  # figure files are named by figure, not tolerance
                folder = folder / f"pm{tolerance}"
            try:
                written = builder(store.db, folder, tolerance=tolerance, matrix=spec.name,
                                  **entry.params)
            except tables.EmptyResult as exc:
                missing.append(f"{spec.name}: figure {entry.name}: {exc}")
                continue
            out.print(f"{spec.name}: figure {entry.name} -> {len(written)} files in {folder}")
    return missing


def measured_cost(db: Any, registry: Any, paths: list[Path], workers: int
                  ) -> dict[str, Any] | None:
    """`regime bench cost`'s row for all of `paths` run in order on `workers`, priced from
    the times `db` stores; None when it stores none."""
    from regime.core.benchmarks.cost import estimate, measured_prices

    prices = measured_prices(db)
    if not prices.step_s:
        return None
    specs = load_matrices(paths, registry)
    return cost_row("all", estimate([m for _, m in specs], registry, prices, [workers]))


@app.command()
def cells(
    db: Annotated[Path, typer.Option(help="Results database.")] = Path("results.db"),
    matrix: Annotated[str | None, typer.Option(help="Only cells this matrix defined.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """List stored cells: matrix, labels, configuration tag, status, episodes, last run,
    provenance and whether the cell is superseded (no matrix's latest run expanded it)."""
    from regime.core.store import Store, StoreError, cell_listing

    try:
        store = Store.open(db, create=False)
    except StoreError as exc:
        fail(str(exc))
    rows = [r for r in cell_listing(store.db) if matrix is None or matrix in r["matrices"]]
    if as_json:
        print(json.dumps(rows, indent=2))
        return
    grid = RichTable(title=f"cells in {db}")
    for column in ("matrix", "domain", "detector", "config", "seed", "status", "episodes", "run",
                   "provenance", "superseded"):
        grid.add_column(column)
    for r in rows:
        grid.add_row(", ".join(r["matrices"]) or r["matrix"], r["domain_label"],
                     r["detector_label"], r["config"], str(r["seed"]), r["status"] or "",
                     f"{r['episodes_stored']}/{r['episodes']}", str(r["run_id"] or ""),
                     r["provenance"], "yes" if r["superseded"] else "")
    out.print(grid)
    superseded = sum(r["superseded"] for r in rows)
    out.print(f"{len(rows)} cells, {superseded} superseded")


@app.command()
def prune(
    db: Annotated[Path, typer.Option(help="Results database.")] = Path("results.db"),
    superseded: Annotated[bool, typer.Option(
        "--superseded/--no-superseded", help="Delete superseded cells.")] = True,
    failed: Annotated[bool, typer.Option("--failed/--no-failed", help="Delete failed cells.")]
    = True,
    retire: Annotated[list[str] | None, typer.Option(
        "--retire", help="A matrix taken out of experiments/ (repeatable): its cells go too, "
        "unless another matrix's latest run defines them.")] = None,
    yes: Annotated[bool, typer.Option("--yes", help="Do not ask for confirmation.")] = False,
) -> None:
    """Delete superseded and/or failed cells with their episodes, metrics and traces, in one
    transaction, after showing what goes."""
    from regime.core.store import FAILED, Store, StoreError, cell_listing

    if not db.exists():
        fail(f"{db}: no such database (run `regime run MATRIX.yaml` first)")
    try:
        store = Store.open(db)  # deletes
    except StoreError as exc:
        fail(str(exc))
    listing = cell_listing(store.db)
    retired = set(retire or ())
    unknown = retired - {m for r in listing for m in r["matrices"]}
    if unknown:
        fail(f"--retire: no cell of {sorted(unknown)} in {db}; expected a matrix whose latest "
             "run is stored")

    def why(r: dict[str, Any]) -> str | None:
        if superseded and r["superseded"]:
            return "superseded"
        if r["matrices"] and set(r["matrices"]) <= retired:
            return "retired"
        return r["status"] if failed and r["status"] == FAILED else None

    doomed = [r for r in listing if why(r)]
    if not doomed:
        out.print("nothing to prune")
        return
    grid = RichTable(title=f"to delete from {db}")
    for column in ("why", "matrix", "domain", "detector", "config", "seed", "episodes"):
        grid.add_column(column)
    for r in doomed:
        grid.add_row(why(r), r["matrix"], r["domain_label"], r["detector_label"], r["config"],
                     str(r["seed"]), str(r["episodes_stored"]))
    out.print(grid)
    episodes = sum(r["episodes_stored"] for r in doomed)
    if not yes and not typer.confirm(f"Delete {len(doomed)} cells and {episodes} episodes?"):
        fail("nothing deleted", code=1)
    before = db.stat().st_size
    counts = store.delete_cells(r["hash"] for r in doomed)
    store.db.vacuum()
    out.print(f"deleted {counts['cells']} cells, {counts['episodes']} episodes, "
              f"{counts['episode_metrics']} metric values, {counts['traces']} traces; "
              f"{db}: {before / 1e6:.1f} MB -> {db.stat().st_size / 1e6:.1f} MB")


@app.command()
def plugins(
    ctx: typer.Context,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    check: Annotated[bool, typer.Option(
        "--check", help="Import and check every component now (a lazy one is otherwise "
        "checked only when first used).")] = False,
) -> None:
    """List every plugin component by kind and name, with its provider, version and status.

    Exits 1 when any plugin or component is broken (a component waiting for an optional
    extra that is not installed is listed as unavailable, not broken)."""
    group = ctx.find_root().command
    group.plugin_commands()  # loads them, so a command that does not load shows as broken
    registry = group.registry
    if check:
        registry.check_all()
    rows = registry.rows()
    if as_json:
        print(json.dumps(rows, indent=2))
    else:
        grid = RichTable(title="regime plugins")
        for column in ("kind", "name", "provider", "version", "plugin", "status"):
            grid.add_column(column)
        for row in rows:
            status = row["status"]
            style = {"ok": "green", "unavailable": "yellow"}.get(status.split(":")[0], "red")
            name = row["name"] + (" (default)" if row.get("default") else "")
            grid.add_row(row["kind"], name, row["provider"], row["version"], row["plugin"],
                         f"[{style}]{escape(status)}[/{style}]")
        out.print(grid)
    if registry.problems():
        raise typer.Exit(1)


@docs_app.command("matrix")
def docs_matrix() -> None:
    """Print docs/matrix.md: every field of a matrix, from its schema, and an example."""
    from regime.core.matrixdoc import reference

    example = _experiments() / "showcase.yaml"
    sys.stdout.write(reference(f"experiments/{example.name}", example.read_text()))


NameArgument = Annotated[str, typer.Argument(
    help="Component name: lowercase letters, digits, hyphens; the package is regime-NAME.")]
IntoOption = Annotated[Path, typer.Option("--into", help="Folder to write regime-NAME/ into.")]


def _new(kind: str, name: str, into: Path) -> None:
    from regime.core.scaffold import scaffold

    try:
        root = scaffold(kind, name, into)
    except ValueError as exc:
        fail(str(exc))
    out.print(f"wrote {root}/: pip install -e {root} && pytest {root}", markup=False,
              highlight=False, soft_wrap=True)


@new_app.command("detector")
def new_detector(name: NameArgument, into: IntoOption = Path(".")) -> None:
    """Write regime-NAME/: a detector plugin that passes `regime audit NAME`."""
    _new("detector", name, into)


@new_app.command("domain")
def new_domain(name: NameArgument, into: IntoOption = Path(".")) -> None:
    """Write regime-NAME/: a tiny domain plugin with two partner types."""
    _new("domain", name, into)


@new_app.command("metric")
def new_metric(name: NameArgument, into: IntoOption = Path(".")) -> None:
    """Write regime-NAME/: a metric plugin computed on every stored episode."""
    _new("metric", name, into)


DomainOption = Annotated[str | None, typer.Option(
    help="Domain plugin name. Default: the registered default domain (`regime plugins`).")]


def _default_of(registry: Any, kind: str, option: str) -> str:
    """The default `kind` a plugin registers, for a command whose `option` was not given."""
    from regime.core.registry import PluginError

    try:
        return registry.default(kind)
    except PluginError as exc:
        fail(f"{option}: {exc}")


def _params(pairs: list[str] | None, option: str = "--param") -> dict[str, Any]:
    """k=v pairs, each value read as YAML (2, 0.5, true, [1, 2], "Full UA-ToM", text)."""
    import yaml

    params: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            fail(f"{option}: expected KEY=VALUE; got {pair!r}")
        try:
            params[key] = yaml.safe_load(value)
        except yaml.YAMLError:
            params[key] = value
    return params


def _detector_class(registry: Any, name: str, params: dict[str, Any], what: str) -> Any:
    """A registered detector whose Config accepts `params`; else one line per problem, exit 2."""
    from pydantic import ValidationError

    from regime.core.matrix import format_loc
    from regime.core.registry import PluginError

    try:
        cls = registry.get("detector", name)
    except PluginError as exc:
        fail(f"{what}: {exc}")
    try:
        cls.Config.model_validate(params)
    except ValidationError as exc:
        fail([f"--param {format_loc(e['loc'])}: {e['msg']}; got {e.get('input')!r}"
              + (f" ({name})" if what != "audit" else "") for e in exc.errors()])
    return cls


@app.command()
def audit(
    detector: Annotated[str, typer.Argument(help="A registered detector.")],
    param: Annotated[list[str] | None, typer.Option(
        "--param", help="A detector option KEY=VALUE (repeatable; VALUE is read as YAML).")]
    = None,
    domain: Annotated[list[str] | None, typer.Option(
        "--domain", help="A registered domain whose shapes to use, or 'continuous' / "
        "'discrete' (repeatable). Default: both synthetic domains.")] = None,
    horizon: Annotated[int | None, typer.Option(
        "--horizon", help="Steps per random episode. Default: a matrix's default horizon "
        "(200), past every switch window.")] = None,
    format: Annotated[str, typer.Option("--format", help="rich or json.")] = "rich",
) -> None:
    """Run the conformance probes on DETECTOR, untrained and briefly fitted on random
    episodes, probing it on fresh ones; exit 1 on any violation."""
    from regime.core import conformance

    registry = _registry()
    params = _params(param)
    cls = _detector_class(registry, detector, params, "audit")
    if horizon is not None and horizon < conformance.MIN_HORIZON:
        fail(f"--horizon: expected at least {conformance.MIN_HORIZON} steps; got {horizon}")
    infos = _audit_domains(registry, domain or list(conformance.SYNTHETIC))
    rows = _audit_rows(registry, detector, params, cls.learned, infos, horizon)
    if format == "json":
        print(json.dumps(rows, indent=2))
    else:
        _print_audit(detector, rows)
    if any(row["result"] == "fail" for row in rows):
        raise typer.Exit(1)


def _audit_domains(registry: Any, names: list[str]) -> dict[str, Any]:
    """The DomainInfo of each --domain: a synthetic one by its name, a registered domain's
    without starting its simulator; an unknown name exits 2."""
    from regime.core import conformance
    from regime.core.registry import PluginError

    infos = {}
    for name in names:
        if name in conformance.SYNTHETIC:
            infos[name] = conformance.SYNTHETIC[name]
            continue
        from regime.core.benchmarks.speed import resolve_info

        try:
            infos[name] = resolve_info(registry, name)
        except PluginError as exc:
            fail(f"--domain: {exc}")
    return infos


def _audit_rows(registry: Any, detector: str, params: dict[str, Any], learned: bool,
                infos: dict[str, Any], horizon: int | None) -> list[dict[str, Any]]:
    """One row per probe, domain and state (a learned detector untrained and fitted, others
    as fitted: fit() ran), each subject in a scratch directory removed afterwards."""
    import tempfile

    from regime.core import conformance

    rows = []
    with tempfile.TemporaryDirectory(prefix="regime-audit-") as tmp:
        states = conformance.STATES if learned else ("fitted",)  # fitted: fit() ran
        for name, info in infos.items():
            for state in states:
                workdir = Path(tmp) / f"{name}-{state}"
                subject = conformance.Subject(registry, detector, params, info, state, workdir,
                                              horizon=horizon)
                for result in conformance.run_probes(subject):
                    dev = result.deviation
                    rows.append({"probe": result.probe, "domain": name, "state": state,
                                 "result": result.status,
                                 "deviation": dev if dev is None or dev < float("inf") else "inf",
                                 "detail": result.detail})
    return rows


def _print_audit(detector: str, rows: list[dict[str, Any]]) -> None:
    """The audit's rows as a rich table, results coloured (pass, fail, anything else)."""
    grid = RichTable(title=f"regime audit {detector}")
    for column in ("probe", "domain", "state", "result", "largest deviation", "detail"):
        grid.add_column(column, overflow="fold")
    for row in rows:
        style = {"pass": "green", "fail": "red"}.get(row["result"], "yellow")
        dev = row["deviation"]
        dev = "" if dev is None else dev if isinstance(dev, str) else f"{dev:.3g}"
        grid.add_row(row["probe"], row["domain"], row["state"],
                     f"[{style}]{row['result']}[/{style}]", dev, escape(row["detail"]))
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
    domain: DomainOption = None,
    steps: Annotated[int, typer.Option(min=10)] = 400,
    format: Annotated[str, typer.Option("--format")] = "rich",
) -> None:
    """Episode-loop steps/s against the raw simulator, side by side."""
    from regime.core.registry import PluginError

    registry = _registry()
    domain = domain or _default_of(registry, "domain", "--domain")
    try:
        cls = registry.get("domain", domain)
    except PluginError as exc:
        fail(f"--domain: {exc}")
    figures = cls.bench(steps=steps)
    if figures is None:
        fail(f"--domain: domain {domain!r} has no benchmark")
    _print_figures([{"domain": domain, **figures}], format, f"bench env: {domain}")


ADAPTATION_COLUMNS = ["detector", "episodes", "post_switch_collisions", "pre_switch_collisions",
                      "total_collisions", "crt", "placements", "placements_post",
                      "soups_after", "strategy_correct", "strategy_latency"]


@bench_app.command("adaptation")
def bench_adaptation(
    domain: DomainOption = None,
    episodes: Annotated[int, typer.Option(min=1, help="Test episodes per detector.")] = 48,
    seed: Annotated[int, typer.Option(help="Cell seed of the episodes (a matrix seed).")] = 0,
    protocol: Annotated[str | None, typer.Option(help="Default: the domain's first.")] = None,
    detectors: Annotated[list[str] | None, typer.Option(
        "--detector", help="Repeatable; detectors that need no fitting. Default: the controls "
        "(the no-detection and oracle roles).")] = None,
    by_transition: Annotated[bool, typer.Option(help="Also one row per transition.")] = False,
    format: Annotated[str, typer.Option("--format")] = "rich",
) -> None:
    """Closed-loop no-detect vs oracle: post-switch collisions, CRT, task progress."""
    from regime.core.benchmarks import speed as bench
    from regime.core.matrix import MatrixError
    from regime.core.registry import PluginError

    registry = _registry()
    domain = domain or _default_of(registry, "domain", "--domain")
    names = detectors or registry.with_role("no-detection") + registry.with_role("oracle")
    try:
        rows = bench.adaptation(registry, domain, names, episodes, seed, protocol)
    except (PluginError, MatrixError, ValueError) as exc:
        fail(f"bench adaptation: {exc}")
    if format == "json":
        print(json.dumps(rows, indent=2))
        return
    present = [c for c in ADAPTATION_COLUMNS if any(c in r for r in rows)]
    title = f"bench adaptation: {domain}, seed {seed}, {episodes} episodes per detector"
    _print_figures([r for r in rows if r["transition"] == "all"], format, title, present)
    if by_transition:
        _print_figures([r for r in rows if r["transition"] != "all"], format,
                       "per transition", ["transition", *present])


OBSERVABILITY_COLUMNS = ["transition", "episodes", "d<=1", "d<=2", "d<=3", "d<=5", "llr<=3",
                         "pseudo/ep", "jump±3", "jump±5", "jump FA/ep", "acc w1", "acc w3",
                         "acc w5", "acc w10"]


def _observability_row(name: str, block: dict[str, Any]) -> dict[str, Any]:
    d, llr, acc = block["diverged_within"], block["evidence_within"], block["window_accuracy"]
    jump = block["jump_rule_detection"]
    return {"transition": name, "episodes": block["episodes"],
            **{f"d<={k}": d[k] for k in ("1", "2", "3", "5")}, "llr<=3": llr["3"],
            "pseudo/ep": block["pseudo_switches_per_episode"], "jump±3": jump["3"],
            "jump±5": jump["5"], "jump FA/ep": block["jump_rule_false_alarms"],
            **{f"acc w{w}": acc[w] for w in ("1", "3", "5", "10")}}


def _print_observability(result: dict[str, Any]) -> None:
    title = (f"bench observability: {result['domain']} ({result['protocol']}), seed "
             f"{result['seed']}, {result['episodes']} open-loop episodes")
    rows = [_observability_row("all", result["overall"])]
    rows += [_observability_row(t["transition"], t) for t in result["transitions"]]
    _print_figures(rows, "rich", title, OBSERVABILITY_COLUMNS)
    types = [{"type": t["type"], "steps": t["steps"],
              "pseudo/200 steps": t["pseudo_switches_per_200_steps"],
              "action change p99.5": t["action_change_p995"],
              "mean change p99.5": t["mean_change_p995"], "acc w1": t["window_accuracy"]["1"],
              "acc w1 by phase": ", ".join(f"{p} {v:.2f}" for p, v in t["phases"].items()
                                           if v is not None)}
             for t in result["types"]]
    _print_figures(types, "rich", "per type (steps inside a segment)")
    out.print(f"d: steps from t_s to mean actions {2:g} noise sd apart (1 = seen at once); "
              f"llr: to a log-likelihood ratio of log 100; pseudo: within-segment changes above "
              f"{result['pseudo_threshold']:.3g} (exceeded by 90% of switches); jump rule "
              f"thresholds {result['jump_thresholds']}; accuracy: the better of logistic "
              "regression and a random forest on the last w steps")


@bench_app.command("observability")
def bench_observability(
    domain: Annotated[str | None, typer.Option(
        help="Domain plugin name (with --matrix: a domain label of the matrix). Default: the "
        "registered default domain, or every evaluated domain of the matrix.")] = None,
    matrix: Annotated[Path | None, typer.Option(
        help="Watch this matrix's domain entries as its cells run them (options, protocol, "
        "horizon, switch window, transitions).")] = None,
    protocol: Annotated[str | None, typer.Option(help="Default: the domain's first.")] = None,
    episodes: Annotated[int, typer.Option(min=4, help="Open-loop episodes per domain.")] = 120,
    seed: Annotated[int, typer.Option(help="Cell seed of the episodes (a matrix seed); tune "
                                      "on seeds no reported figure uses.")] = 0,
    workers: Annotated[int, typer.Option(min=1, help="Processes playing episodes.")] = 1,
    format: Annotated[str, typer.Option("--format")] = "rich",
    db: Annotated[Path | None, typer.Option(
        help="Also store the figures here, one row per domain entry, with the domain spec, "
        "episode key and code they measured (`regime report` shows a row beside a matrix's "
        "entry only while they are today's).")] = None,
) -> None:
    """What a domain lets any detector see of a switch: per ordered transition, how soon the
    new type's actions depart from a shadow of the old type's, pseudo-switches within types,
    a jump rule's detection and how far a short window tells the type (open-loop episodes)."""
    from regime.core.benchmarks import observability as obs
    from regime.core.matrix import MatrixError, load_matrix
    from regime.core.registry import PluginError
    from regime.core.store import Store, StoreError

    registry = _registry()
    spec = None
    if matrix is not None:
        if protocol is not None:
            fail("--protocol: the matrix gives each domain's protocol; expected no --protocol")
        try:
            spec = load_matrix(matrix, registry)
        except MatrixError as exc:
            fail(exc.problems)
    else:
        domain = domain or _default_of(registry, "domain", "--domain")
    try:
        domains = obs.watched_domains(registry, domain, protocol, spec)
        problems = [p for d in domains if (p := obs.check_observable(registry, d))]
    except (PluginError, ValueError) as exc:
        fail(f"bench observability: {exc}")
    if problems:
        fail(problems)
    try:
        store = Store.open(db) if db is not None else None  # a bad db fails before the bench
    except StoreError as exc:
        fail(str(exc))
    results = [obs.observability(registry, d, seed, episodes, workers) for d in domains]
    if store is not None:
        _store_observability(store, results, spec.name if spec is not None else None)
    if format == "json":
        print(json.dumps(results[0] if len(results) == 1 else results, indent=2))
        return
    for result in results:
        _print_observability(result)


def _store_observability(store: Any, results: list[dict[str, Any]], matrix: str | None
                         ) -> None:
    """One row per domain entry: name its label, mode its protocol, and figures that carry
    what it measured (`domain_hash`, `episode_key`, `code`), matched per entry by
    `regime.results.match_observability`."""
    import socket

    from regime.core.runner import git_state

    state = git_state()
    store.write_benchmarks(
        {"kind": "observability", "name": r["domain"], "host": socket.gethostname(),
         "mode": r["protocol"], "figures": json.dumps(r), "matrix": matrix, **state}
        for r in results)


@bench_app.command("latency")
def bench_latency(
    detectors: Annotated[list[str] | None, typer.Option("--detector", help="Repeatable.")] = None,
    param: Annotated[list[str] | None, typer.Option(
        "--param", help="An option KEY=VALUE of every --detector (repeatable; VALUE is read as "
        "YAML); mode=stream|window times that mode only.")] = None,
    domain: DomainOption = None,
    steps: Annotated[int, typer.Option(min=10, help="Timed steps per row, over all rounds.")] = 500,
    rounds: Annotated[int, typer.Option(min=1, help="Interleaved rounds; figures are medians "
                                        "over them.")] = 20,
    format: Annotated[str, typer.Option("--format")] = "rich",
    db: Annotated[Path | None, typer.Option(help="Also store the figures here.")] = None,
) -> None:
    """Per-step latency at batch 1 for each detector (the inference table), its networks'
    share, the framework's floor (a no-op learned detector) and ratios to a same-size eager
    model timed in the same rounds."""
    from regime.core.benchmarks import speed as bench
    from regime.core.registry import PluginError
    from regime.core.store import Store, StoreError

    registry = _registry()
    domain = domain or _default_of(registry, "domain", "--domain")
    params = _params(param)
    if params and not detectors:
        fail("--param: name the detectors it applies to with --detector")
    names = detectors or sorted(registry.names("detector"))
    for name in names:
        _detector_class(registry, name, params, "--detector")
    try:
        info = bench.resolve_info(registry, domain)
    except PluginError as exc:
        fail(f"--domain: {exc}")
    try:
        store = Store.open(db) if db is not None else None  # a bad db fails before the bench
    except StoreError as exc:
        fail(str(exc))
    rows = bench.latency(registry, names, info, steps, params=params, rounds=rounds)
    if store is not None:
        try:
            store_latency(store, rows, None)
        except StoreError as exc:
            fail(str(exc))
    _print_figures(rows, format, f"bench latency ({domain} shapes, batch 1, one thread, CPU time; "
                   "stream: one step, window: each step re-runs the last T steps (paper: 50); "
                   f"medians of {rounds} interleaved rounds)",
                   ["detector", "mode", "options", "params", "mean_ms", "p99_ms", "median_ms",
                    "network_ms", "overhead_ms", "step_to_network", "ratio_to_reference",
                    "budget_pct", "window_speedup", "error"])


@bench_app.command("store")
def bench_store(
    db: Annotated[Path, typer.Option(help="Measure the rows stored here.")] = Path("results.db"),
    matrices: Annotated[list[Path] | None, typer.Argument(
        help="Matrices to project. Default: the default matrix set (`regime plugins`).")]
    = None,
    limit_mb: Annotated[float, typer.Option(help="Exit 1 above this projection.")] = 150.0,
    matrix_set_name: MatrixSetOption = None,
    format: Annotated[str, typer.Option("--format")] = "rich",
) -> None:
    """Bytes per stored cell, episode and traced step (measured on DB's rows), and the
    projected size of the matrices run in full."""
    from regime.core.benchmarks import store as store_bench
    from regime.core.matrix import MatrixError, load_matrix
    from regime.core.store import StoreError

    registry = _registry()
    paths = _matrices_or_set(matrices, matrix_set_name, registry)
    try:
        specs = [load_matrix(p, registry) for p in paths]
    except MatrixError as exc:
        fail(exc.problems)
    if not db.exists():
        fail(f"{db}: no such database (run `regime run MATRIX.yaml` first)")
    try:
        sizes = store_bench.measure(db)
    except StoreError as exc:
        fail(str(exc))
    if not sizes.traced:
        fail(f"{db}: no traced episodes to measure")
    measured = [{"domain": d, "detector": det, "steps": n, "bytes_per_step": round(full, 1),
                 "without_embedding": round(bare, 1)}
                for (d, det), (full, bare, n) in sorted(sizes.traced.items())]
    measured += [{"domain": d, "detector": "(per episode)", "bytes_per_step": None,
                  "steps": None, "without_embedding": None, "bytes": round(b, 1)}
                 for d, b in sorted(sizes.episode.items())]
    _print_figures(measured, format, f"bytes per traced step, measured on {db}",
                   ["domain", "detector", "steps", "bytes_per_step", "without_embedding",
                    "bytes"])
    projected, total = [], 0.0
    for path, spec in zip(paths, specs, strict=True):
        p = store_bench.project(spec, registry, sizes)
        total += p["trace_bytes"] + p["row_bytes"]
        projected.append({
            "matrix": path.name, "cells": p["cells"], "episodes": p["episodes"],
            "traced_steps": p["traced_steps"],
            "traces_mb": round(p["trace_bytes"] / 1e6, 1),
            "rows_mb": round(p["row_bytes"] / 1e6, 1),
            "total_mb": round((p["trace_bytes"] + p["row_bytes"]) / 1e6, 1),
            "note": _projection_note(p),
        })
    _print_figures(projected, format, "projected size of each matrix run in full")
    verdict = "under" if total <= limit_mb * 1e6 else "OVER"
    if format != "json":
        out.print(f"projected total: {total / 1e6:.1f} MB ({verdict} the {limit_mb:.0f} MB limit)")
    if total > limit_mb * 1e6:
        raise typer.Exit(1)


def _projection_note(projection: dict[str, Any]) -> str:
    notes = []
    if projection["missing"]:
        notes.append(f"domains not measured: {', '.join(sorted(projection['missing']))}")
    if projection["estimated"]:
        notes.append("estimated from the domain's largest trace: "
                     + ", ".join(sorted(projection["estimated"])))
    return "; ".join(notes)


def cost_row(name: str, cost: dict[str, Any]) -> dict[str, Any]:
    row = {"matrices": name, "test_cpu_h": cost["test_s"] / 3600,
           "data_cpu_h": cost["data_s"] / 3600, "fit_cpu_h": cost["fit_s"] / 3600,
           "longest_fit_h": cost["longest_fit_s"] / 3600}
    for workers, seconds in cost["wall_s"].items():
        row[f"wall_h_{workers}w"] = seconds / 3600
    if cost.get("sim_floor_s") is not None:
        floor = cost["sim_floor_s"] + cost["train_floor_s"]
        row["floor_h"] = floor / 3600
        for workers, seconds in cost["wall_s"].items():
            row[f"cost_per_floor_{workers}w"] = seconds * workers / floor if floor else None
    row["shared_fits"] = cost["shared_fits"]
    row["unmeasured"] = ", ".join(cost["guessed"])
    return row


def load_matrices(paths: list[Path], registry: Any, max_episodes: int | None = None,
                  overrides: list[str] | None = None) -> list[tuple[Path, Any]]:
    """Every matrix validated before any is used; the problems of all of them, one line
    each, exit 2."""
    from regime.core.matrix import MatrixError, load_matrix

    problems, specs = [], []
    for path in paths:
        try:
            specs.append((path, load_matrix(path, registry, max_episodes, overrides or [])))
        except MatrixError as exc:
            problems += exc.problems
    if problems:
        fail(problems)
    return specs


@bench_app.command("cost")
def bench_cost(
    matrices: Annotated[list[Path] | None, typer.Argument(
        help="Default: the default matrix set (`regime plugins`).")] = None,
    db: Annotated[Path, typer.Option(help="Results db whose times price the work.")]
    = Path("results.db"),
    machines: Annotated[list[int] | None, typer.Option("--machines", min=1,
                                                       help="Repeatable.")] = None,
    cores: Annotated[int, typer.Option(min=1, help="Worker cores per machine.")] = 2,
    matrix_set_name: MatrixSetOption = None,
    format: Annotated[str, typer.Option("--format")] = "rich",
) -> None:
    """Estimate what running MATRICES costs on N machines, from the per-step and per-fit
    times stored in DB (an estimate: see regime.core.benchmarks.cost). Each matrix alone,
    then all of them run one after another, sharing what the caches share."""
    from regime.core.benchmarks.cost import estimate, measured_prices
    from regime.core.store import Store, StoreError

    registry = _registry()
    try:
        prices = measured_prices(Store.open(db, create=False).db)
    except StoreError as exc:
        fail(str(exc))
    specs = load_matrices(_matrices_or_set(matrices, matrix_set_name, registry), registry)
    workers = [n * cores for n in machines or [1, 4, 16]]
    rows = [cost_row(p.name, estimate(m, registry, prices, workers)) for p, m in specs]
    rows.append(cost_row("all", estimate([m for _, m in specs], registry, prices, workers)))
    _print_figures(rows, format, f"estimated cost (priced from {db}; wall_h_Nw: the runner's "
                   f"schedule on N workers, {cores} per machine; an estimate)")


def _matrix_domain(matrix: Path, domain: str | None, registry: Any,
                   overrides: list[str] | None) -> tuple[Any, str]:
    """A bench command's matrix (--set overrides applied) and the evaluated domain (label)
    it names, the first by default; one-line errors for either."""
    from regime.core.matrix import MatrixError, load_matrix

    try:
        spec = load_matrix(matrix, registry, overrides=overrides or [])
    except MatrixError as exc:
        fail(exc.problems)
    labels = [d.key for d in spec.domains if d.evaluate]
    label = domain or labels[0]
    if label not in labels:
        fail(f"--domain: expected one of {labels}; got {label!r}")
    return spec, label


@bench_app.command("matrix")
def bench_matrix(
    matrices: Annotated[list[Path] | None, typer.Argument(
        help="Default: the default matrix set (`regime plugins`).")] = None,
    episodes: Annotated[int, typer.Option(min=1, help="Sample: test episodes per cell.")] = 4,
    train: Annotated[int, typer.Option(min=1, help="Sample: training episodes.")] = 16,
    val: Annotated[int, typer.Option(min=1, help="Sample: validation episodes.")] = 8,
    epochs: Annotated[int, typer.Option(min=2, help="Sample: epochs per fit.")] = 2,
    workers: Annotated[int, typer.Option(min=1, help="Sample: worker processes.")] = 1,
    project: Annotated[list[int] | None, typer.Option(
        "--project", min=1, help="Project onto this many workers (repeatable).")] = None,
    matrix_set_name: MatrixSetOption = None,
    format: Annotated[str, typer.Option("--format")] = "rich",
    overrides: SetOption = None,
) -> None:
    """Profile each MATRIX on a short sample (its first seed, a few test episodes per cell,
    short fits, in a throwaway db and cache: every stage of the real runner) and project the
    full matrix's cost from it: per stage and detector, CPU hours, wall hours on the
    runner's schedule, and the cost over the floors (raw simulator + training loops)."""
    from regime.core.benchmarks import speed as bench
    from regime.core.benchmarks.cost import Shared, estimate, sampled_prices
    from regime.core.matrix import expand

    registry = _registry()
    specs = load_matrices(_matrices_or_set(matrices, matrix_set_name, registry), registry,
                          overrides=overrides)
    targets = project or [2]
    rows, detector_rows, all_prices, all_floors = [], [], [], {}
    for path, matrix in specs:
        sample = bench.sample_matrix(matrix, episodes, train, val, epochs)
        with _progress() as progress:
            summary = bench.run_sample(registry, sample, workers, progress)
        report_failures(summary)
        floors = bench.domain_floors(registry, matrix)
        all_floors.update(floors)
        if format != "json":
            _print_profile(summary.timings, workers, floors,
                           f"{path.name}: sample (seed {sample.seeds[0]}, {episodes} episodes "
                           f"per cell, fits on {train} / {val} episodes x {epochs} epochs)")
        prices = sampled_prices(summary.timings, expand(sample, registry))
        all_prices.append(prices)
        cost = estimate(matrix, registry, prices, targets, floors=floors)
        rows.append(cost_row(path.name, cost))
        for label, parts in cost["by_detector"].items():
            detector_rows.append({"matrix": path.name, "detector": label,
                                  "test_cpu_h": parts.get("test_s", 0.0) / 3600,
                                  "fit_cpu_h": parts.get("fit_s", 0.0) / 3600})
    if len(specs) > 1:
        cost = estimate([m for _, m in specs], registry, all_prices, targets, Shared(),
                        floors=all_floors)
        rows.append(cost_row("all, in order (shared work once)", cost))
    if format == "json":
        print(json.dumps({"projection": rows, "by_detector": detector_rows}, indent=2))
        return
    _print_figures(detector_rows, format, "projected CPU hours per detector (full size)")
    _print_figures(rows, format, "projected cost of each matrix at full size (wall_h_Nw: the "
                   "runner's schedule on N workers; floor_h: raw simulator + training loops)")


@bench_app.command("train")
def bench_train(
    detectors: Annotated[list[str] | None, typer.Option(
        "--detector", help="Learned detector (repeatable; default: the registered default "
        "detector, `regime plugins`).")] = None,
    param: Annotated[list[str] | None, typer.Option(
        "--param", help="KEY=VALUE detector option (repeatable).")] = None,
    iters: Annotated[int, typer.Option(min=1, help="Timed steps per shape.")] = 3,
    format: Annotated[str, typer.Option("--format")] = "rich",
) -> None:
    """Training throughput (windows per CPU second, one thread): the model's own scan
    against a naive per-step loop, for 64 x 50-step windows and 16 whole 200-step episodes."""
    from pydantic import ValidationError

    from regime.core.benchmarks import speed as bench
    from regime.core.registry import PluginError

    registry = _registry()
    params = _params(param or [], "--param")
    rows = []
    for name in detectors or [_default_of(registry, "detector", "--detector")]:
        try:
            cls = registry.get("detector", name)
            cls.Config.model_validate(params)
        except PluginError as exc:
            fail(f"--detector: {exc}")
        except ValidationError as exc:
            fail(f"--param: {exc.errors()[0]['msg']} ({name})")
        if not getattr(cls, "learned", False):
            fail(f"--detector: {name} is not a learned detector")
        rows += bench.train_throughput(registry, name, iters=iters, params=params)
    _print_figures(rows, format, "bench train (windows per CPU second)")


# bench sweep and bench diagnose: which of a matrix's domains, and a smaller training set
MatrixDomainOption = Annotated[str | None, typer.Option(
    help="Domain label in the matrix (default: the first evaluated one).")]
TrainOption = Annotated[int | None, typer.Option(min=1, help="Training episodes.")]
ValOption = Annotated[int | None, typer.Option(min=1, help="Validation episodes.")]
EpochsOption = Annotated[int | None, typer.Option(min=1)]


@bench_app.command("sweep")
def bench_sweep(
    matrix: Annotated[Path, typer.Argument(help="Matrix giving the domain, training settings, "
                                           "backbone and calibration tolerance.")],
    detector: Annotated[str, typer.Option(help="Detector plugin name.")],
    grid: Annotated[list[str], typer.Option("--grid", help="PARAM=V1,V2,... (repeatable; "
                                            "values are YAML scalars).")],
    domain: MatrixDomainOption = None,
    seed: Annotated[int, typer.Option()] = 0,
    train: TrainOption = None,
    val: ValOption = None,
    epochs: EpochsOption = None,
    format: Annotated[str, typer.Option("--format")] = "rich",
    overrides: SetOption = None,
) -> None:
    """A hyper-parameter sweep selected on validation episodes only (calibrated switch F1)."""
    import yaml
    from pydantic import ValidationError

    from regime.core.benchmarks import speed as bench
    from regime.core.registry import PluginError

    registry = _registry()
    spec, label = _matrix_domain(matrix, domain, registry, overrides)
    try:
        cls = registry.get("detector", detector)
    except PluginError as exc:
        fail(f"--detector: {exc}")
    values: dict[str, list[Any]] = {}
    for item in grid:
        name, sep, text = item.partition("=")
        if not sep or not name or not text:
            fail(f"--grid: expected PARAM=V1,V2,...; got {item!r}")
        values[name] = [yaml.safe_load(v) for v in text.split(",")]
    base = next((d.params for d in spec.detectors if d.key == detector), {})
    for name, options in values.items():
        for value in options:
            try:
                cls.Config.model_validate({**base, name: value})
            except ValidationError as exc:
                first = exc.errors()[0]
                fail(f"--grid {name}={value!r}: {first['msg']}")
    rows = bench.sweep(registry, spec, label, detector, values, base, seed, train, val, epochs)
    _print_figures(rows, format, f"bench sweep: {detector} on {label} ({matrix.name}, "
                   "validation episodes only)")


DIAGNOSE_TRAINING = ["variant", "pos_weight", "epochs", "train_switch", "val_switch",
                     "val_switch_min_epoch", "val_total_min_epoch", "params", "seconds"]
DIAGNOSE_HEAD = ["variant", "threshold", "threshold_quantile", "val_f1", "detected", "late",
                 "missed", "false_alarms", "area", "detect_at_budget", "ece", "ece_unweighted",
                 "mean_s_switch", "mean_s_far"]


def _curve_summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per variant and loss term: the first and last epoch's values, and the validation
    minimum with its epoch (every epoch is in --format json)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["variant"], row["term"]), []).append(row)
    out = []
    for (variant, term), found in groups.items():
        val = [(r["val"], r["epoch"]) for r in found if r["val"] is not None]
        train = [r["train"] for r in found if r["train"] is not None]
        best = min(val) if val else (None, None)
        out.append({"variant": variant, "term": term,
                    "train first": train[0] if train else None,
                    "train last": train[-1] if train else None,
                    "val first": val[0][0] if val else None, "val min": best[0],
                    "at epoch": best[1], "val last": val[-1][0] if val else None})
    return out


@bench_app.command("diagnose")
def bench_diagnose(
    matrix: Annotated[Path, typer.Argument(help="Matrix giving the domain, training settings, "
                                           "backbone, calibration tolerance and the "
                                           "detectors' parameters.")],
    detectors: Annotated[list[str], typer.Option("--detector", help="Learned detector "
                                                 "(repeatable).")],
    domain: MatrixDomainOption = None,
    seed: Annotated[int, typer.Option()] = 0,
    train: TrainOption = None,
    val: ValOption = None,
    epochs: EpochsOption = None,
    vary: Annotated[list[str] | None, typer.Option(
        "--vary", help="Variant families: pos-weight, pathways, train-on, select "
        "(repeatable; default all), or none.")] = None,
    pos_weights: Annotated[list[float] | None, typer.Option(
        "--pos-weight", min=0.0, help="Fixed switch weights (repeatable; default 1, 4, 16).")]
    = None,
    format: Annotated[str, typer.Option("--format")] = "rich",
    overrides: SetOption = None,
) -> None:
    """Why a detector detects what it does, on training and validation episodes only:
    learning curves per loss term, the switch head's calibration, and variants (switch
    weighting, pathways, windows vs whole episodes) fitted like `regime run`'s cells."""
    from regime.core.benchmarks import diagnose

    registry = _registry()
    spec, label = _matrix_domain(matrix, domain, registry, overrides)
    families = list(diagnose.FAMILIES) if not vary else [] if vary == ["none"] else vary
    unknown = [f for f in families if f not in diagnose.FAMILIES]
    if unknown:
        fail(f"--vary: expected {', '.join(diagnose.FAMILIES)} or none; got {unknown[0]!r}")
    if pos_weights is not None and any(w <= 0 for w in pos_weights):
        fail("--pos-weight: expected a weight > 0")
    training = {k: v for k, v in (("train_episodes", train), ("val_episodes", val),
                                  ("epochs", epochs)) if v is not None}
    try:
        diagnose.variants(registry, spec, detectors, families)
    except ValueError as exc:
        fail(str(exc))
    result = diagnose.diagnose(
        registry, spec, label, detectors, seed, training, families,
        pos_weights or diagnose.POS_WEIGHTS,
        progress=lambda line: err.print(line, markup=False, highlight=False))
    if format == "json":
        print(json.dumps(result, indent=2))
        return
    where = f"{label} of {matrix.name}, seed {seed}, validation episodes"
    _print_figures(result["variants"], format, f"bench diagnose: training ({where})",
                   DIAGNOSE_TRAINING)
    _print_figures(result["variants"], format, f"switch head at the calibrated threshold and "
                   f"threshold-free ({where})", DIAGNOSE_HEAD)
    _print_figures(_curve_summary(result["curves"]), format, "learning curves per loss term")
    baseline = {r["variant"] for r in result["variants"] if r["family"] == "matrix"}
    _print_figures([r for r in result["reliability"] if r["variant"] in baseline], format,
                   "reliability of s_t against the switch label (validation steps)")
    profile = [{"variant": r["variant"], "series": r["series"], "far": r["far"],
                **{f"{lag:+d}": r[lag] for lag in range(*diagnose.LAGS)}}
               for r in result["profile"] if r["variant"] in baseline]
    _print_figures(profile, format, "mean at t_s + lag, and far from any change (validation)")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
