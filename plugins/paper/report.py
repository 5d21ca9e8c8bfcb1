"""`regime report`: every table of the paper beside ours, the scale we ran at, and a verdict
for each of the paper's claims, as REPRODUCTION.md and one self-contained HTML page.

Our numbers come only from the results database, through the registered table builders
(`regime table --table T --matrix M --tolerance K --ci` builds the same table); the paper's
come only from paper.yaml; what each claim compares, and how, only from claims.yaml.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Any

import sqlite_utils

from regime import EmptyResult, Registry, Stat, Table, format_value, results

from .claims import FAILS, HOLDS, NOT_COMPARABLE, Claim, Verdict, describe, judge
from .document import Block, Bullets, Grid, Heading, Paragraph, to_html, to_markdown
from .figures import OurFigures
from .paper import (
    Missing,
    OursSpec,
    Paper,
    PaperTable,
    Value,
    finite,
    paper_value,
    parse_number,
    plain,
)

DEFAULT_TOLERANCE = 3  # the tables' default: the paper's operational window (Sec. "Metrics")
TITLE = "Reproducing UA-ToM: the paper's tables and claims beside ours"
DASH = "–"


# ----------------------------------------------------------------------------- our tables


@dataclass(frozen=True)
class Source:
    """Where a paper matrix's results are read: a stored matrix and, when that matrix holds
    several conditions, the one condition (domain label) standing for the paper's."""

    matrix: str
    condition: str | None = None

    def __str__(self) -> str:
        return self.matrix + (f", condition {self.condition}" if self.condition else "")


class OurTables:
    """Our tables, each built once per (table, matrix, tolerance), and each matrix's cells.
    `sources` says where a paper matrix is read when not from the stored matrix of its name."""

    def __init__(self, db: sqlite_utils.Database, registry: Registry,
                 sources: dict[str, Source] | None = None) -> None:
        self.db = db
        self.registry = registry
        self.sources = sources or {}
        self._tables: dict[tuple, Table | Missing] = {}
        self._cells: dict[Source, list[results.StoredCell]] = {}

    def source(self, matrix: str) -> Source:
        return self.sources.get(matrix, Source(matrix))

    def stored(self, matrix: str | None) -> str | None:
        return self.source(matrix).matrix if matrix is not None else None

    def condition(self, matrix: str | None) -> str | None:
        return self.source(matrix).condition if matrix is not None else None

    def cells(self, matrix: str | None) -> list[results.StoredCell]:
        if matrix is None:
            return []
        return self._load(self.source(matrix))

    def _load(self, source: Source) -> list[results.StoredCell]:
        if source not in self._cells:
            try:
                cells = results.load_cells(self.db, source.matrix)
            except EmptyResult:
                cells = []
            self._cells[source] = [c for c in cells if source.condition in (None, c.condition)]
        return self._cells[source]

    def labels(self, matrix: str) -> list[str]:
        """Every domain label of the stored matrix, whichever condition the report reads."""
        return list(dict.fromkeys(c.domain_label
                                  for c in self._load(Source(self.source(matrix).matrix))))

    def table(self, name: str, matrix: str | None, tolerance: int,
              **params: Any) -> Table | Missing:
        key = (name, self.stored(matrix), tolerance, tuple(sorted(params.items())))
        if key not in self._tables:
            if matrix is not None and not self.cells(matrix):
                self._tables[key] = Missing(f"matrix {self.stored(matrix)!r} has no stored "
                                            "episodes" + (f" of condition "
                                                          f"{self.condition(matrix)!r}"
                                                          if self.condition(matrix) else ""))
            else:
                try:
                    builder = self.registry.get("table", name)
                    self._tables[key] = builder(self.db, tolerance=tolerance, ci=True,
                                                matrix=self.stored(matrix), **params)
                except EmptyResult as exc:
                    self._tables[key] = Missing(str(exc))
        return self._tables[key]

    def command(self, spec: OursSpec, tolerance: int) -> str:
        matrix = f" --matrix {self.stored(spec.matrix)}" if spec.matrix else ""
        return f"regime table --table {spec.table}{matrix} --tolerance {tolerance} --ci"


def our_value(value: Any, column: Any) -> Value | Missing:
    """One cell of our table as a rule reads it and as the report prints it."""
    if isinstance(value, Stat):
        if not finite(value.mean):
            return Missing("undefined")
        ci = (float(value.low), float(value.high)) if finite(value.low) and finite(
            value.high) else None
        return Value(float(value.mean), format_value(value, column), ci)
    if isinstance(value, str):
        return Value(parse_number(value), value)
    if finite(value):
        return Value(float(value), format_value(value, column))
    return Missing("undefined")


def _label(row: dict[str, Any], key: str) -> str:
    return str(row.get(key, "")).removesuffix(results.PRIVILEGED_MARK)


class PaperView:
    """The paper's numbers for one table: its transcribed rows and the figures its text
    places in the table's cells. At another detection tolerance the paper gives none."""

    def __init__(self, paper: Paper, table_id: str, tolerance: int | None = None) -> None:
        self.spec = paper.all_tables()[table_id]
        self.placed = paper.placed(table_id)
        self.reason = None
        paper_tolerance = self.spec.tolerance
        if tolerance is not None and paper_tolerance is not None and tolerance != \
                paper_tolerance:
            self.reason = f"the paper gives no table at ±{tolerance}"

    def rows(self) -> list[str]:
        return list(dict.fromkeys([*self.spec.rows, *(r for r, _ in self.placed)]))

    def columns(self) -> list[str]:
        return list(dict.fromkeys([*self.spec.columns, *(c for _, c in self.placed)]))

    def get(self, row: str, column: str) -> Value | Missing:
        if self.reason:
            return Missing(self.reason)
        if row in self.spec.rows and column in self.spec.columns:
            return paper_value(self.spec.rows[row][self.spec.columns.index(column)])
        if (row, column) in self.placed:
            return paper_value(self.placed[(row, column)])
        return Missing("the paper gives no value")


@dataclass
class OurView:
    """Our numbers for one paper table: our table's rows matched to the paper's row names
    (paper.yaml `ours`), under one variant (a row filter such as {Mode: window})."""

    spec: PaperTable
    paper: Paper
    table: Table | Missing
    cells: list[results.StoredCell]
    variant: dict[str, str] = field(default_factory=dict)
    paper_rows: list[str] = field(default_factory=list)
    condition: str | None = None  # only this condition's rows, where the table has several

    def pattern(self, row: str) -> str | None:
        ours = self.spec.ours
        if row in ours.rows:
            return ours.rows[row]
        return self.paper.methods.get(row, row)

    def _candidates(self) -> list[dict[str, Any]]:
        if isinstance(self.table, Missing):
            return []
        where = dict(self.variant)
        if self.condition is not None and "Domain" in self.table.column_names():
            where["Domain"] = self.condition
        return [r for r in self.table.rows
                if all(str(r.get(k)) == v for k, v in where.items())]

    def match(self, row: str) -> dict[str, Any] | Missing:
        if isinstance(self.table, Missing):
            return self.table
        pattern = self.pattern(row)
        if pattern is None:
            return Missing("no counterpart in our tables")
        found = [r for r in self._candidates() if fnmatchcase(_label(r, self.spec.ours.key),
                                                              pattern)]
        if not found:
            return Missing(f"no row {pattern!r} in our {self.spec.ours.table} table")
        if len(found) > 1:
            names = ", ".join(str(r.get(self.spec.ours.key)) for r in found)
            return Missing(f"{len(found)} rows match {pattern!r} ({names})")
        return found[0]

    def rows(self) -> list[str]:
        return self.paper_rows

    def get(self, row: str, column: str) -> Value | Missing:
        got = self.match(row)
        if isinstance(got, Missing):
            return got
        name = self.spec.ours.columns.get(column, column)
        columns = {c.name: c for c in self.table.columns}
        if name not in columns:
            return Missing(f"no column {name!r} in our {self.spec.ours.table} table")
        return our_value(got.get(name), columns[name])

    def unmatched(self) -> list[dict[str, Any]]:
        """Our rows that no paper row maps to (shown as ours only)."""
        taken = {id(m) for m in (self.match(r) for r in self.paper_rows) if isinstance(m, dict)}
        return [r for r in self._candidates() if id(r) not in taken]

    def row_cells(self, row: dict[str, Any]) -> list[results.StoredCell]:
        label = _label(row, self.spec.ours.key)
        return [c for c in self.cells if c.detector_label == label]

    @property
    def seeds(self) -> int | None:
        return len({c.seed for c in self.cells}) if self.cells else None


def views(tables: OurTables, paper: Paper, table_id: str, tolerance: int | None = None,
          variant: dict[str, str] | None = None) -> tuple[OurView, PaperView]:
    """Ours and the paper's numbers for one paper table, at `tolerance` (default the
    paper's)."""
    spec = paper.all_tables()[table_id]
    tol = tolerance if tolerance is not None else spec.tolerance or DEFAULT_TOLERANCE
    paper_view = PaperView(paper, table_id, tolerance)
    ours = OurView(spec, paper, tables.table(spec.ours.table, spec.ours.matrix, tol),
                   tables.cells(spec.ours.matrix), variant or {}, paper_view.rows(),
                   tables.condition(spec.ours.matrix))
    return ours, paper_view


@dataclass
class Judged:
    claim: Claim
    ours: Verdict
    paper: Verdict


def judge_all(tables: OurTables, paper: Paper, claims: Iterable[Claim]) -> list[Judged]:
    out = []
    for claim in claims:
        ours, paper_view = views(tables, paper, claim.table, claim.tolerance, claim.variant)
        out.append(Judged(
            claim,
            judge(claim, ours, paper_view, paper, seeds=ours.seeds),
            judge(claim, paper_view, paper_view, paper, paper_own=True),
        ))
    return out


# ----------------------------------------------------------------------------- sections


def _counts(cells: list[results.StoredCell]) -> tuple[str, str]:
    if not cells:
        return DASH, DASH
    return str(len({c.seed for c in cells})), str(sum(len(c.episodes) for c in cells))


def _spread(values: Iterable[Any]) -> tuple[float | None, str]:
    """(the value when all agree, else None; its text, a range when they differ)."""
    shown = sorted({v for v in values if v is not None})
    if not shown:
        return None, DASH
    if len(shown) == 1:
        return shown[0], f"{shown[0]:,}"
    return None, f"{shown[0]:,}–{shown[-1]:,}"


def scale_of(cells: list[results.StoredCell]) -> dict[str, tuple[float | None, str]]:
    """What a matrix was run at, read from its stored cell specs and episodes."""
    training = [c.spec["training"] for c in cells if "training" in c.spec]
    per_method: dict[str, int] = {}
    for c in cells:
        per_method[c.detector_label] = per_method.get(c.detector_label, 0) + len(c.episodes)
    return {
        "methods": _spread([len(per_method)]),
        "seeds": _spread([len({c.seed for c in cells})]),
        "episodes_per_seed": _spread(len(c.episodes) for c in cells),
        "episodes_per_method": _spread(per_method.values()),
        "horizon": _spread(c.horizon for c in cells),
        "train_episodes": _spread(t.get("train_episodes") for t in training),
        "epochs": _spread(t.get("epochs") for t in training),
    }


SCALE_ROWS = {"methods": "Methods", "seeds": "Seeds",
              "episodes_per_seed": "Test episodes per seed and method",
              "episodes_per_method": "Test episodes per method", "horizon": "Horizon (steps)",
              "train_episodes": "Training episodes per seed", "epochs": "Epochs"}


def cost_paragraph(cost: dict[str, Any], db_name: str) -> Paragraph:
    guessed = [g for g in cost["unmeasured"].split(", ") if g]
    unmeasured = (f"; {len(guessed)} not measured here, so priced as the slowest measured "
                  f"detector or the domain's mean: {', '.join(guessed[:4])}"
                  + (", ..." if len(guessed) > 4 else "") if guessed else "")
    return Paragraph(
        f"The paper's full protocol ({', '.join(cost['matrices'])}) would take about "
        f"**{cost['wall_h']:.1f} h** on one machine with {cost['workers']} workers: "
        f"{cost['test_cpu_h']:.1f} CPU-h of test episodes, {cost['data_cpu_h']:.1f} of "
        f"open-loop datasets, {cost['fit_cpu_h']:.1f} of fits, priced from the per-step and "
        f"per-fit times this db stores (`regime bench cost --db {db_name} --machines 1`; an "
        f"estimate{unmeasured}).")


def scale_section(tables: OurTables, paper: Paper) -> list[Block]:
    rows = []
    for matrix, protocol in paper.protocols.items():
        cells = tables.cells(matrix)
        source = tables.source(matrix)
        name = matrix if source == Source(matrix) else f"{matrix} (stored as {source})"
        if not cells:
            rows.append([name, "not run", DASH, DASH, DASH])
            continue
        for key, (number, text) in scale_of(cells).items():
            expected = getattr(protocol, key, None)
            if key == "episodes_per_method" and protocol.seeds and protocol.episodes_per_seed:
                expected = protocol.seeds * protocol.episodes_per_seed
            share = f"{100 * number / expected:.0f}%" if number is not None and expected \
                else DASH
            rows.append([name, SCALE_ROWS[key],
                         f"{expected:,}" if expected is not None else "not stated", text, share])
    return [
        Heading("Scale"),
        Paragraph("What each paper matrix was run at here, read from its stored cell specs and "
                  "episodes, beside the paper's protocol (paper.yaml `protocols`; Sec. "
                  "\"Experimental Setup\"; methods: the rows of its table)."),
        Grid(["Matrix", "Quantity", "Paper", "Ours", "Ours / paper"], rows),
    ]


def _row_cells(ours: OurView, matched: dict | Missing) -> tuple[str, str, str]:
    if isinstance(matched, Missing):
        return DASH, DASH, DASH
    seeds, episodes = _counts(ours.row_cells(matched))
    return str(matched.get(ours.spec.ours.key, "")), seeds, episodes


def _variant_name(variant: dict[str, str]) -> str:
    return " ".join(f"({v})" for v in variant.values())


def table_section(tables: OurTables, paper: Paper, table_id: str,
                  figures: OurFigures | None = None) -> list[Block]:
    spec = paper.all_tables()[table_id]
    tolerance = spec.tolerance or DEFAULT_TOLERANCE
    kind = "Figure" if table_id in paper.figure_tables else "Table"
    blocks: list[Block] = [Heading(f"{kind} {spec.label}: {spec.title}", 3)]
    first, paper_view = views(tables, paper, table_id, None, spec.ours.variants[0])
    columns = paper_view.columns()
    where = (f"matrix {tables.source(spec.ours.matrix)}" if spec.ours.matrix
             else "the stored latency benchmark")
    line = (f"Paper: Sec. {spec.section}. Ours: `{tables.command(spec.ours, tolerance)}`, "
            f"{where}")
    if isinstance(first.table, Missing):
        blocks.append(Paragraph(f"{line}: not available ({first.table.reason})."))
    else:
        seeds, episodes = _counts(first.cells)
        counts = f", {seeds} seeds, {episodes} test episodes" if first.cells else ""
        blocks.append(Paragraph(f"{line}{counts}."))
    header = ["Paper row", "Ours", "Seeds", "Episodes"]
    for column in columns:
        header += [f"{column} (paper)", f"{column} (ours)"]
    rows = []
    extra: list[list[str]] = []
    for variant in spec.ours.variants:
        ours, _ = views(tables, paper, table_id, None, variant)
        for row in paper_view.rows():
            matched = ours.match(row)
            label, seeds, episodes = _row_cells(ours, matched)
            cells = [f"{row} {_variant_name(variant)}".strip(), label or DASH, seeds, episodes]
            for column in columns:
                got, mine = paper_view.get(row, column), ours.get(row, column)
                cells += [got.text if isinstance(got, Value) else DASH,
                          mine.text if isinstance(mine, Value) else DASH]
            rows.append(cells)
        for row in ours.unmatched():
            label, seeds, episodes = _row_cells(ours, row)
            cells = [f"(ours only) {_variant_name(variant)}".strip(), label, seeds, episodes]
            for column in columns:
                name = spec.ours.columns.get(column, column)
                col = next((c for c in ours.table.columns if c.name == name), None)
                mine = our_value(row.get(name), col) if col is not None else Missing("")
                cells += [DASH, mine.text if isinstance(mine, Value) else DASH]
            extra.append(cells)
    notes = list(first.table.notes) if isinstance(first.table, Table) else []
    blocks.append(Grid(header, rows + extra, notes))
    return blocks + _figures(figures, spec.ours.matrix, table_id)


def _figures(figures: OurFigures | None, matrix: str | None, section: str) -> list[Block]:
    return figures.beside(matrix, section) if figures is not None else []


def transitions_section(tables: OurTables, paper: Paper,
                        figures: OurFigures | None = None) -> list[Block]:
    """Hard detection per method and transition (the numbers of the paper's heatmap figure,
    which prints none) for each paper matrix with detector episodes."""
    blocks: list[Block] = []
    for matrix in paper.protocols:
        table = tables.table("transitions", matrix, DEFAULT_TOLERANCE)
        if not isinstance(table, Table):
            continue
        blocks += [Heading(f"{matrix}: {table.title.lower()}", 3),
                   Paragraph(f"Ours: `regime table --table transitions --matrix "
                             f"{tables.stored(matrix)} --tolerance {DEFAULT_TOLERANCE}`, "
                             f"matrix {tables.source(matrix)}."),
                   _grid(table), *_figures(figures, matrix, "transitions")]
    if not blocks:
        return []
    return [Heading("Detection per transition"),
            Paragraph("Hard detection at ±3 of every method on each transition, pooled over "
                      "seeds (the methods and the Oracle; the no-detection control never "
                      "alarms).")] + blocks


OBSERVABILITY_COLUMNS = ["Transition", "Episodes", "d ≤ 1", "d ≤ 3", "LLR ≤ 3", "Pseudo / ep",
                         "Jump ±3", "Acc. w1", "Acc. w5"]


def _percent(share: Any) -> str:
    return DASH if share is None else f"{100 * share:.0f}"


def _bench_row(name: str, block: dict[str, Any] | None) -> list[str]:
    """One transition's figures of a stored bench (shares as %), dashes where it has none."""
    if block is None:
        return [name] + [DASH] * (len(OBSERVABILITY_COLUMNS) - 1)
    d, acc = block["diverged_within"], block["window_accuracy"]
    pseudo = block["pseudo_switches_per_episode"]
    return [name, str(block["episodes"]), _percent(d.get("1")), _percent(d.get("3")),
            _percent(block["evidence_within"].get("3")),
            DASH if pseudo is None else f"{pseudo:.2f}",
            _percent(block["jump_rule_detection"].get("3")), _percent(acc.get("1")),
            _percent(acc.get("5"))]


def observability_command(tables: OurTables, matrix: str, label: str, seed: int,
                          episodes: int, files: dict[str, str], db_name: str) -> str:
    """The `regime bench observability` that measures one domain entry of a stored matrix."""
    stored = tables.source(matrix).matrix
    domain = f" --domain {label}" if len(tables.labels(matrix)) > 1 else ""
    return (f"regime bench observability --matrix {files.get(stored, f'{stored}.yaml')}"
            f"{domain} --seed {seed} --episodes {episodes} --db {db_name}")


def observability_entry(tables: OurTables, matrix: str, condition: str,
                        cells: list[results.StoredCell],
                        benches: list[results.ObservabilityBench], files: dict[str, str],
                        db_name: str) -> list[Block]:
    """One evaluated domain entry of a paper matrix: its stored bench's figures per ordered
    transition, then its ceiling beside each method's hard detection at ±3 (the
    `transitions` table's numbers), or one line saying no matching bench is stored."""
    domain = cells[0].spec["domain"]
    seeds = sorted({c.seed for c in cells})
    heading = Heading(f"{matrix}: {condition} (protocol {domain.get('protocol')}, "
                      f"H={domain.get('horizon')})", 3)
    found = results.match_observability(benches, tables.registry, domain, seeds)
    if found.bench is None:
        episodes = max(4, max(len(c.episodes) for c in cells))
        command = observability_command(tables, matrix, cells[0].domain_label, seeds[0],
                                        episodes, files, db_name)
        return [heading, Paragraph(f"No observability bench of this entry is shown: "
                                   f"{found.problem}; `{command}` measures it.")]
    bench = found.bench
    figures = bench.figures
    command = observability_command(tables, matrix, cells[0].domain_label, int(bench.seed),
                                    bench.episodes, files, db_name)
    per_transition = {t["transition"]: t for t in figures.get("transitions", [])}
    table = tables.table("transitions", matrix, DEFAULT_TOLERANCE)
    rows = [r for r in table.rows if r.get("Domain") == condition] \
        if isinstance(table, Table) else []
    columns = {c.name: c for c in table.columns} if isinstance(table, Table) else {}
    stored = sorted({e.transition for c in cells for e in c.episodes})
    names = stored + [t for t in per_transition if t not in stored]
    bench_rows = [_bench_row(t.replace("->", "→"), per_transition.get(t)) for t in names]
    bench_rows.append(_bench_row("all", figures.get("overall")))
    detection = []
    for t in [*names, "all"]:
        block = figures.get("overall") if t == "all" else per_transition.get(t)
        ceiling = _percent(block["diverged_within"].get("3")) if block else DASH
        column = columns.get("Mean" if t == "all" else t)
        detection.append([t.replace("->", "→"), ceiling] + [
            format_value(r.get(column.name), column) if column is not None else DASH
            for r in rows])
    source = tables.stored(matrix)
    ran = [c for c in cells if c.spec.get("code", {}).get("domain") != bench.code]
    other = (f" Its cells ran other environment or partner code than today's (and the "
             f"bench's): `regime run {files.get(source, f'{source}.yaml')}` reruns them."
             if ran else "")
    return [
        heading,
        Paragraph(f"Ours: `{command}`, seed {bench.seed}'s first {bench.episodes} test episodes "
                  "played open loop; detection: `regime table --table transitions --matrix "
                  f"{source} --tolerance {DEFAULT_TOLERANCE}`, pooled over seeds "
                  f"{', '.join(map(str, seeds))}.{other}"),
        Grid(OBSERVABILITY_COLUMNS, bench_rows,
             ["Shares in %; pseudo: within-type changes of the mean action as large as 90% of "
              "the switches'; jump: a threshold on the action change at one false alarm per "
              "200 steps; acc.: a classifier naming the type from the last w steps."]),
        Grid(["Transition", "Ceiling (d ≤ 3)", *[str(r["Method"]) for r in rows]], detection,
             ["Hard detection at ±3 (%); all: the bench's episodes pooled, each method's mean "
              "over transitions."] + (list(table.notes) if isinstance(table, Table) else [])),
    ]


def observability_section(tables: OurTables, paper: Paper, files: dict[str, str] | None = None,
                          db_name: str = "results.db") -> list[Block]:
    """What a switch shows in the partner's actions (`regime bench observability`) beside
    what each method detects, for every evaluated domain entry of each paper matrix's stored
    matrix; a bench counts only when it measured that entry's episodes under today's code."""
    benches = results.load_observability(tables.db)
    blocks: list[Block] = []
    for matrix in paper.protocols:
        by_condition: dict[str, list[results.StoredCell]] = {}
        for c in tables.cells(matrix):
            by_condition.setdefault(c.condition, []).append(c)
        for condition, cells in by_condition.items():
            blocks += observability_entry(tables, matrix, condition, cells, benches,
                                          files or {}, db_name)
    if not blocks:
        return []
    return [Heading("Beyond the paper: what a switch shows in the partner's actions"),
            Paragraph("d is the number of steps from the switch until the new type's mean "
                      "action departs from what the old type would have done on the same "
                      "views (2 noise sd; 1 = visible at once), so d ≤ 3, the share of "
                      "switches visible within 3 steps, is the ceiling of hard detection at "
                      "±3 for any detector that reads the partner's actions (LLR ≤ 3: an "
                      "ideal observer's evidence reaches 100:1 within 3 steps; docs/metrics.md, "
                      "\"Observability\").")] + blocks


def _grid(table: Table) -> Grid:
    header = [c.title for c in table.columns]
    body = [[format_value(r.get(c.name), c) for c in table.columns] for r in table.rows]
    return Grid(header, body, list(table.notes))


def _short(verdict: Verdict) -> str:
    return verdict.text if len(verdict.text) <= 400 else verdict.text[:397] + "..."


def _own(verdict: Verdict) -> str:
    """The paper's own verdict; 'no numbers' where the paper gives none to apply it to."""
    return "no numbers" if verdict.status == NOT_COMPARABLE else verdict.status


def verdict_section(judged: list[Judged]) -> list[Block]:
    counts = {s: sum(j.ours.status == s for j in judged) for s in (HOLDS, FAILS, NOT_COMPARABLE)}
    rows = [[str(i), j.claim.claim, j.ours.status, _short(j.ours), _own(j.paper)]
            for i, j in enumerate(judged, 1)]
    return [
        Heading("Verdicts"),
        Paragraph(f"{len(judged)} claims: **{counts[HOLDS]} hold**, **{counts[FAILS]} do not "
                  f"hold**, **{counts[NOT_COMPARABLE]} not comparable** here. Each rule and "
                  "tolerance is in `plugins/paper/claims.yaml` (docs/report.md); "
                  "the last column applies the same rule to the paper's own numbers."),
        Grid(["#", "Claim", "Here", "Numbers (ours)", "On the paper's own numbers"], rows),
    ]


def claims_section(judged: list[Judged], paper: Paper, tables: OurTables) -> list[Block]:
    blocks: list[Block] = [Heading("Claims in detail")]
    for i, j in enumerate(judged, 1):
        claim = j.claim
        spec = paper.all_tables()[claim.table]
        tolerance = claim.tolerance or spec.tolerance or DEFAULT_TOLERANCE
        items = [
            f"Paper (Sec. {claim.section}): “{plain(claim.quote)}”",
            f"Compared on {spec.label}, ours from `{tables.command(spec.ours, tolerance)}`"
            + (f" rows {_variant_name(claim.variant)}" if claim.variant else ""),
            "Holds when: " + "; and ".join(describe(claim, paper))
            + (f"; at least {claim.min_seeds} seeds" if claim.min_seeds > 1 else ""),
            f"Here: **{j.ours.status}**: {j.ours.text}",
            f"On the paper's own numbers: {_own(j.paper)}: {j.paper.text}",
        ]
        blocks += [Heading(f"{i}. {claim.claim}", 3), Bullets(items)]
    return blocks


def provenance_section(db: sqlite_utils.Database, matrices: Iterable[str]) -> list[Block]:
    names = set(matrices)
    rows = []
    for run in results.load_runs(db):
        if run.matrix not in names:
            continue
        dirty = run.git_dirty
        rows.append([str(run.id), str(run.matrix), (run.git_commit or DASH)[:10],
                     DASH if dirty is None else "yes" if dirty else "no",
                     str(run.status or DASH), str(run.command or DASH)])
    if not rows:
        return []
    blocks: list[Block] = [Heading("Runs"), Grid(["Run", "Matrix", "Commit", "Dirty tree",
                                                  "Status", "Command"], rows)]
    if any(r[3] == "yes" for r in rows):
        blocks.append(Paragraph("Some results come from a dirty tree: their code is not exactly "
                                "the commit shown."))
    return blocks


def _ranking(table: Table, rows: list[dict[str, Any]], column: str) -> str:
    """Method rows ordered by a column's mean, best first, with their values."""
    col = next(c for c in table.columns if c.name == column)
    ranked = sorted((r for r in rows if finite(getattr(r.get(column), "mean", None))),
                    key=lambda r: -r[column].mean)
    return ", ".join(f"{r['Method']} {format_value(Stat(r[column].mean), col)}"
                     for r in ranked)


def operating_section(tables: OurTables, paper: Paper,
                      figures: OurFigures | None = None) -> list[Block]:
    """Our threshold-free view (not in the paper) of each paper matrix whose stored matrix
    has open-loop scoring episodes: a method's standing at the calibrated threshold can hang
    on where that threshold landed, its area under detection against false alarms cannot."""
    blocks: list[Block] = []
    for matrix in paper.protocols:
        table = tables.table("operating", matrix, DEFAULT_TOLERANCE)
        if not isinstance(table, Table):
            continue
        source = tables.source(matrix)
        blocks += [Heading(f"{matrix}: {table.title.lower()}", 3),
                   Paragraph(f"Ours: `regime table --table operating --matrix {source.matrix} "
                             f"--tolerance {DEFAULT_TOLERANCE}`, matrix {source}."),
                   _grid(table), *_figures(figures, matrix, "operating")]
        roles = {c.method: c.role for c in tables.cells(matrix)}
        methods = [r for r in table.rows if roles.get(r["Method"]) == "method"]
        ranking = []
        for condition in dict.fromkeys(r.get("Domain", "") for r in methods):
            rows = [r for r in methods if r.get("Domain", "") == condition]
            where = f"{condition}: " if condition else ""
            ranking += [f"{where}by area: {_ranking(table, rows, 'Area')}",
                        f"{where}by detection at the calibrated threshold: "
                        f"{_ranking(table, rows, 'Det. cal.')}"]
        if ranking:
            blocks.append(Bullets(ranking))
    if not blocks:
        return []
    return [Heading("Beyond the paper: threshold-free detection"),
            Paragraph("Hard detection at ±3 against false alarms per episode as the threshold "
                      "sweeps, on open-loop scoring episodes every detector of a seed shares "
                      "(docs/metrics.md); the methods (not the controls) ranked by the area "
                      "and by detection at their calibrated threshold.")] + blocks


def paired_matrices(tables: OurTables, paper: Paper) -> dict[str, Table]:
    """Each other stored matrix whose cells face a paper matrix's stored episodes with the same
    detector and params (the `paired` table), with that table."""
    sources = {tables.stored(m) for m in paper.protocols}
    found = {}
    for matrix in dict.fromkeys(run.matrix for run in results.load_runs(tables.db)):
        if matrix in sources or matrix is None:
            continue
        table = tables.table("paired", matrix, DEFAULT_TOLERANCE, seeds=False)
        if isinstance(table, Table) and any(r["Matrix"] in sources for r in table.rows):
            found[matrix] = table
    return found


def paired_section(paired: dict[str, Table]) -> list[Block]:
    """Our stored matrices beside the paper matrices they share episodes with (e.g. the
    reduced scale's seed fitted at the paper's training size): what a configuration change
    does, episode for episode."""
    blocks: list[Block] = []
    for matrix, table in paired.items():
        blocks += [Heading(table.title, 3),
                   Paragraph(f"Ours: `regime table --table paired --matrix {matrix} "
                             f"--tolerance {DEFAULT_TOLERANCE} --ci --param seeds=false` (each "
                             "seed's pairs: without `--param`)."),
                   _grid(table)]
    if not blocks:
        return []
    return [Heading("Beyond the paper: the same episodes under another configuration"),
            Paragraph("Stored matrices whose cells face the very test episodes of a paper "
                      "matrix's cells (the same resolved domain and seed) with the same "
                      "detector and params, each pair side by side with the options that "
                      "differ.")] + blocks


def build(db: sqlite_utils.Database, registry: Registry, paper: Paper, claims: list[Claim],
          sources: dict[str, Source] | None = None, db_name: str = "results.db",
          full_cost: dict[str, Any] | None = None, figures: Path | None = None,
          link: str = "", matrix_files: dict[str, str] | None = None) -> list[Block]:
    """The whole report as a document; `full_cost`: what the full protocol would cost, for a
    report read from other (reduced) matrices; `figures`: the folder the listed figures are
    written to (none drawn without it), which the Markdown links as `link`; `matrix_files`:
    each stored matrix's YAML, as the commands the report names give it."""
    tables = OurTables(db, registry, sources)
    drawn = None if figures is None else OurFigures(
        db, registry, paper, {m: tables.stored(m) for m in paper.protocols}, figures, link,
        DEFAULT_TOLERANCE)
    judged = judge_all(tables, paper, claims)
    blocks: list[Block] = [
        Heading(TITLE, 1),
        Paragraph(f"Generated by `regime report --db {db_name}`. Every number marked ours is "
                  f"read from `{db_name}` through the table builders; every number marked "
                  "paper is from `plugins/paper/paper.yaml`, transcribed from the "
                  f"paper ({paper.source}) and checked against its .tex by the test suite. "
                  "Ours: mean ± sd across seeds of per-seed means, [95% bootstrap CI over "
                  "episodes, stratified by seed]; values without a CI are across-seed "
                  "statistics (R, floor, CV), quantiles, per-seed rates or benchmark "
                  "figures."),
    ]
    blocks += verdict_section(judged)
    blocks += scale_section(tables, paper)
    if full_cost is not None:
        blocks.append(cost_paragraph(full_cost, db_name))
    blocks.append(Heading("Tables"))
    for table_id in paper.all_tables():
        blocks += table_section(tables, paper, table_id, drawn)
    blocks += transitions_section(tables, paper, drawn)
    blocks += observability_section(tables, paper, matrix_files, db_name)
    blocks += operating_section(tables, paper, drawn)
    paired = paired_matrices(tables, paper)
    blocks += paired_section(paired)
    blocks += drawn.rest() if drawn is not None else []
    blocks += claims_section(judged, paper, tables)
    blocks += provenance_section(db, [tables.stored(m) for m in paper.protocols] + list(paired))
    return blocks


def write_atomic(outputs: dict[Path, str]) -> None:
    """Write every file or none: each goes to a temporary file beside it first."""
    temps: dict[Path, Path] = {}
    try:
        for path, text in outputs.items():
            handle, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
            with os.fdopen(handle, "w", encoding="utf-8") as f:
                f.write(text)
            temps[path] = Path(temp)
        for path, temp in temps.items():
            os.replace(temp, path)
    finally:
        for temp in temps.values():
            temp.unlink(missing_ok=True)


def render(blocks: list[Block]) -> tuple[str, str]:
    """(Markdown, HTML) of the same document."""
    return to_markdown(blocks), to_html(blocks, TITLE)

