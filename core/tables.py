r"""A generic results table and its renderers: rich, markdown, csv, latex (booktabs), json.

Table builders (plugins) return a Table; the CLI picks the renderer. Values are str, int,
float, None (shown as a dash) or Stat (a mean with an optional spread and 95% CI). JSON rows
are objects keyed by column name; a Stat becomes {"mean", "sd", "ci"} there, and extra
`<name> sd` / `<name> ci_low` / `<name> ci_high` columns in CSV. A spread that is undefined
(NaN: one seed) shows as "± –" (LaTeX "$\pm$ --"), null in JSON and an empty CSV field.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal

DASH = "–"


class EmptyResult(Exception):
    """The database holds nothing this table or figure can be built from."""


@dataclass(frozen=True)
class Stat:
    """A mean, its spread (sd across seeds unless said otherwise) and a bootstrap CI."""

    mean: float
    sd: float | None = None  # None: no spread shown; NaN: undefined (one seed), shown "± –"
    low: float | None = None
    high: float | None = None

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"mean": _num(self.mean)}
        if self.sd is not None:
            out["sd"] = _num(self.sd)
        if self.low is not None and self.high is not None:
            out["ci"] = [_num(self.low), _num(self.high)]
        return out


@dataclass(frozen=True)
class Column:
    name: str  # key in rows, JSON and CSV
    header: str | None = None  # shown in rich / markdown / latex; defaults to name
    align: Literal["l", "c", "r"] = "r"
    digits: int = 2

    @property
    def title(self) -> str:
        return self.header if self.header is not None else self.name


@dataclass
class Table:
    title: str
    columns: list[Column]
    rows: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)
    caption: str | None = None  # latex caption; defaults to the title
    label: str | None = None  # latex \label, e.g. "tab:perseed"
    rules: tuple[int, ...] = ()  # row indices preceded by a horizontal rule (paper's midrules)

    def column_names(self) -> list[str]:
        return [c.name for c in self.columns]


# ----------------------------------------------------------------------------- formatting


def _num(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _missing(x: Any) -> bool:
    return x is None or (isinstance(x, float) and not math.isfinite(x))


def _fmt_number(x: Any, digits: int) -> str:
    if _missing(x):
        return DASH
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        return f"{x:,}" if abs(x) >= 10_000 else str(x)
    return f"{x:.{digits}f}"


def format_value(value: Any, column: Column, pm: str = " ± ") -> str:
    """Plain-text form of one cell: 'm ± sd [lo, hi]'."""
    if isinstance(value, Stat):
        if _missing(value.mean):
            return DASH
        text = _fmt_number(value.mean, column.digits)
        if value.sd is not None:
            text += pm + _fmt_number(value.sd, column.digits)
        if value.low is not None and not _missing(value.low):
            text += f" [{_fmt_number(value.low, column.digits)}, "
            text += f"{_fmt_number(value.high, column.digits)}]"
        return text
    if isinstance(value, str):
        return value
    return _fmt_number(value, column.digits)


# ----------------------------------------------------------------------------- renderers


def render_rich(table: Table) -> Any:
    """A rich.table.Table (the CLI prints it with its console)."""
    from rich.table import Table as RichTable

    justify = {"l": "left", "c": "center", "r": "right"}
    grid = RichTable(title=table.title, caption="\n".join(table.notes) or None)
    for col in table.columns:
        grid.add_column(col.title, justify=justify[col.align])
    for i, row in enumerate(table.rows):
        grid.add_row(
            *(format_value(row.get(c.name), c) for c in table.columns),
            end_section=(i + 1) in table.rules,
        )
    return grid


def render_markdown(table: Table) -> str:
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    sep = {"l": ":---", "c": ":---:", "r": "---:"}
    lines = [f"**{cell(table.title)}**", ""]
    lines.append("| " + " | ".join(cell(c.title) for c in table.columns) + " |")
    lines.append("| " + " | ".join(sep[c.align] for c in table.columns) + " |")
    for row in table.rows:
        lines.append(
            "| " + " | ".join(cell(format_value(row.get(c.name), c)) for c in table.columns) + " |"
        )
    if table.notes:
        lines += [""] + [f"_{cell(n)}_" for n in table.notes]
    return "\n".join(lines) + "\n"


def _csv_layout(table: Table) -> list[tuple[str, Column, str]]:
    """(csv header, column, part) with sd / CI parts for Stat columns that carry them."""
    out = []
    for col in table.columns:
        out.append((col.name, col, "mean"))
        stats = [r.get(col.name) for r in table.rows if isinstance(r.get(col.name), Stat)]
        if any(s.sd is not None for s in stats):
            out.append((f"{col.name} sd", col, "sd"))
        if any(s.low is not None for s in stats):
            out += [(f"{col.name} ci_low", col, "low"), (f"{col.name} ci_high", col, "high")]
    return out


def render_csv(table: Table) -> str:
    """Full precision numbers; missing values are empty fields."""
    layout = _csv_layout(table)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([h for h, _, _ in layout])
    for row in table.rows:
        out = []
        for _, col, part in layout:
            value = row.get(col.name)
            if isinstance(value, Stat):
                value = getattr(value, part)
            elif part != "mean":
                value = None
            out.append("" if _missing(value) else value)
        writer.writerow(out)
    return buf.getvalue()


def render_json(table: Table) -> str:
    rows = []
    for row in table.rows:
        obj = {}
        for col in table.columns:
            value = row.get(col.name)
            obj[col.name] = value.as_json() if isinstance(value, Stat) else _num(value)
        rows.append(obj)
    return json.dumps(rows, indent=2)


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "±": r"$\pm$",
    "→": r"$\to$",
    "†": r"$^\dagger$",
    "‡": r"$^\ddagger$",
    "–": "--",
    "—": "---",
    "Δ": r"$\Delta$",
    "↑": r"$\uparrow$",
    "↓": r"$\downarrow$",
    "μ": r"$\mu$",
    "σ": r"$\sigma$",
}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def _latex_value(value: Any, column: Column) -> str:
    if isinstance(value, Stat):
        if _missing(value.mean):
            return "--"
        text = _fmt_number(value.mean, column.digits)
        if value.sd is not None and _missing(value.sd):
            text = f"${text} \\pm$ --"
        elif value.sd is not None:
            text = f"${text} \\pm {_fmt_number(value.sd, column.digits)}$"
        else:
            text = f"${text}$"
        if value.low is not None and not _missing(value.low):
            lo, hi = (_fmt_number(v, column.digits) for v in (value.low, value.high))
            text += rf" {{\scriptsize [{lo}, {hi}]}}"
        return text
    if isinstance(value, str):
        return latex_escape(value)
    text = _fmt_number(value, column.digits)
    return "--" if text == DASH else text


def render_latex(table: Table) -> str:
    """A complete booktabs table environment (needs only \\usepackage{booktabs})."""
    spec = "@{}" + "".join(c.align for c in table.columns) + "@{}"
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\caption{" + latex_escape(table.caption or table.title) + "}",
    ]
    if table.label:
        lines.append(r"\label{" + table.label + "}")
    lines += [
        r"\begin{tabular}{" + spec + "}",
        r"\toprule",
        " & ".join(r"\textbf{" + latex_escape(c.title) + "}" for c in table.columns) + r" \\",
        r"\midrule",
    ]
    for i, row in enumerate(table.rows):
        if i in table.rules and i > 0:
            lines.append(r"\midrule")
        lines.append(" & ".join(_latex_value(row.get(c.name), c) for c in table.columns) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    if table.notes:
        notes = " ".join(latex_escape(n) for n in table.notes)
        lines.append(r"\par\smallskip{\footnotesize " + notes + "}")
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def render_text(table: Table) -> str:
    """The rich table as plain text (for files and tests)."""
    from rich.console import Console

    console = Console(width=200, record=True, file=io.StringIO(), color_system=None)
    console.print(render_rich(table))
    return console.export_text()


RENDERERS = {
    "rich": render_text,
    "markdown": render_markdown,
    "csv": render_csv,
    "latex": render_latex,
    "json": render_json,
}


def render(table: Table, fmt: str) -> str:
    """The table in one of RENDERERS' formats."""
    try:
        return RENDERERS[fmt](table)
    except KeyError:
        raise ValueError(f"unknown format {fmt!r}; known: {', '.join(RENDERERS)}") from None
