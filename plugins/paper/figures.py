"""The report's figures: each plot a paper matrix lists (`figures:` in the matrix its latest
run stored), drawn from that matrix's cells as an SVG (a PNG from a plot that cannot write
SVG), written beside REPRODUCTION.md for the Markdown to link and inlined in the HTML."""

from __future__ import annotations

import base64
import inspect
import shutil
import tempfile
from pathlib import Path
from typing import Any

from regime import EmptyResult, Registry, results

from .document import Block, Figure, Heading, Paragraph
from .paper import Paper

MEDIA = {".svg": "image/svg+xml", ".png": "image/png"}  # what a page shows, preferred first


def listed(db: Any, matrix: str) -> tuple[list[dict[str, Any]], list[int]]:
    """(the figure entries, the tolerances) of `matrix` as its latest run stored them."""
    specs = [r.spec for r in results.load_runs(db) if r.matrix == matrix and r.spec is not None]
    spec = specs[-1] if specs else {}
    return spec.get("figures") or [], spec.get("tolerances") or []


def _takes(builder: Any, option: str) -> bool:
    params = inspect.signature(builder).parameters
    return option in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


class OurFigures:
    """Draws each listed figure once, when the report reaches the section it sits beside;
    `folder` receives the files, which the Markdown links as `link`/MATRIX/FILE."""

    def __init__(self, db: Any, registry: Registry, paper: Paper, stored: dict[str, str],
                 folder: Path, link: str, tolerance: int) -> None:
        self.db, self.registry, self.paper = db, registry, paper
        self.stored = stored  # paper matrix -> the stored matrix read for it
        self.folder, self.link, self.tolerance = folder, link, tolerance
        self.done: set[tuple[str, str]] = set()

    def beside(self, matrix: str | None, section: str) -> list[Block]:
        """The figures of paper matrix `matrix` that sit beside `section`."""
        if matrix not in self.stored:
            return []
        blocks: list[Block] = []
        for entry in listed(self.db, self.stored[matrix])[0]:
            plot = self.paper.plots.get(entry["name"])
            if plot is not None and plot.beside == section:
                blocks += self._draw(matrix, entry)
        return blocks

    def rest(self) -> list[Block]:
        """Every listed figure no section took."""
        blocks: list[Block] = []
        for matrix, stored in self.stored.items():
            for entry in listed(self.db, stored)[0]:
                blocks += self._draw(matrix, entry)
        return [Heading("Other figures"), *blocks] if blocks else []

    def _draw(self, matrix: str, entry: dict[str, Any]) -> list[Block]:
        name, stored = entry["name"], self.stored[matrix]
        if (matrix, name) in self.done:
            return []
        self.done.add((matrix, name))
        tolerance = (entry.get("tolerances") or listed(self.db, stored)[1]
                     or [self.tolerance])[0]
        ours = f"`regime plot {name} --matrix {stored} --tolerance {tolerance}`"
        paper = self.paper.plots.get(name)
        own = paper.paper.get(matrix) if paper is not None else None
        theirs = (f"paper: {own.label} ({own.title})" if own is not None
                  else "paper: no such figure")
        try:
            builder = self.registry.get("plot", name)
            params = dict(entry.get("params") or {})
            if _takes(builder, "formats"):
                params["formats"] = ["svg"]
            with tempfile.TemporaryDirectory() as tmp:
                paths = builder(self.db, Path(tmp), tolerance=tolerance, matrix=stored,
                                **params)
                return [self._figure(stored, path, f"Ours: {ours}; {theirs}.")
                        for path in self._shown(paths)]
        except Exception as exc:  # a plot that cannot draw costs its figure, not the report
            reason = str(exc) if isinstance(exc, EmptyResult) else f"{type(exc).__name__}: {exc}"
            return [Paragraph(f"Figure {name} of {stored} ({ours}): not available ({reason}); "
                              f"{theirs}.")]

    @staticmethod
    def _shown(paths: list[Path]) -> list[Path]:
        """Per figure (file stem), its SVG, else its PNG."""
        best: dict[str, Path] = {}
        for path in map(Path, paths):
            rank = list(MEDIA).index(path.suffix) if path.suffix in MEDIA else None
            held = best.get(path.stem)
            if rank is not None and (held is None or rank < list(MEDIA).index(held.suffix)):
                best[path.stem] = path
        return list(best.values())

    def _figure(self, stored: str, path: Path, caption: str) -> Figure:
        data = path.read_bytes()
        target = self.folder / stored
        target.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, target / path.name)
        uri = f"data:{MEDIA[path.suffix]};base64,{base64.b64encode(data).decode()}"
        return Figure(f"{self.link}/{stored}/{path.name}", uri, caption)
