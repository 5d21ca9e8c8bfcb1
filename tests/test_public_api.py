"""The public API is the SDK: complete for what the built-in plugins use, and cheap to import."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import regime

REPO = Path(__file__).resolve().parent.parent


def plugin_imports() -> list[tuple[Path, int, str, str]]:
    """(file, line, module, name) for every import under plugins/, relative ones resolved
    to absolute module names."""
    found = []
    for path in sorted((REPO / "plugins").rglob("*.py")):
        package = ["regime", *path.relative_to(REPO).with_suffix("").parts[:-1]]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found += [(path, node.lineno, alias.name, "") for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                module = node.module or ""
                if node.level:
                    base = package[: len(package) - node.level + 1]
                    module = ".".join([*base, module] if module else base)
                found += [(path, node.lineno, module, alias.name) for alias in node.names]
    return found


def test_builtin_plugins_import_no_regime_core():
    imports = plugin_imports()
    assert any(module == "regime" for _, _, module, _ in imports), "the scan found no imports"
    core = [f"{path.relative_to(REPO)}:{line}: {module} {name}".strip()
            for path, line, module, name in imports
            if module == "regime.core" or module.startswith("regime.core.")
            or (module == "regime" and name == "core")]
    assert not core, "plugins import regime.core (use the public `regime` API):\n" + "\n".join(core)


def test_builtin_plugins_import_no_other_plugin():
    """A plugin reaches another's code only through `regime` (e.g. tables and the paper
    report read stored results through `regime.results`, not the metrics plugin)."""
    crossing = []
    for path, line, module, name in plugin_imports():
        own = "regime.plugins." + path.relative_to(REPO / "plugins").parts[0]
        target = f"{module}.{name}" if module == "regime.plugins" else module
        if target.startswith("regime.plugins.") and not (target == own
                                                         or target.startswith(own + ".")):
            crossing.append(f"{path.relative_to(REPO)}:{line}: {target}")
    assert not crossing, "plugins import other plugins:\n" + "\n".join(crossing)


# what reading the results tables with SQL looks like: a cursor or sqlite-utils call, or the
# statement itself in a string
SQL_CALLS = {"execute", "executemany", "executescript", "query", "rows_where", "table_names"}
TABLES = r"(cells|episodes|episode_metrics|traces|openloop|runs|run_cells|benchmarks|failures)"
SQL_TEXT = re.compile(r"\b(select\b.*?\b(from|join)|insert\s+into|update|delete\s+from)\s+"
                      + TABLES + r"\b", re.I | re.S)


def test_builtin_plugins_read_results_only_through_regime_results():
    """No plugin module queries the results tables itself: no SQL, no sqlite-utils table
    access, no sqlite3; core/results.py is the one reader."""
    found = []
    for path in sorted((REPO / "plugins").rglob("*.py")):
        where = path.relative_to(REPO)
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                if any(n.split(".")[0] == "sqlite3" for n in names):
                    found.append(f"{where}:{node.lineno}: imports sqlite3")
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                    and node.func.attr in SQL_CALLS and _on_db(node.func.value):
                found.append(f"{where}:{node.lineno}: .{node.func.attr}(...) on a database")
            elif isinstance(node, ast.Subscript) and _on_db(node.value):
                found.append(f"{where}:{node.lineno}: a table by subscript")
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) \
                    and SQL_TEXT.search(node.value):
                found.append(f"{where}:{node.lineno}: SQL text {node.value[:60]!r}")
    assert not found, "plugins read the store around regime.results:\n" + "\n".join(found)


def _on_db(node: ast.expr) -> bool:
    """Whether an expression names a database or connection (`db`, `store.db`, `conn`...)."""
    name = node.attr if isinstance(node, ast.Attribute) else getattr(node, "id", "")
    return name in {"db", "conn", "connection", "cursor", "database"}


def test_every_name_the_builtin_plugins_take_from_regime_is_exported():
    names = {name for _, _, module, name in plugin_imports() if module == "regime"}
    assert names, "the scan found no `from regime import` names: it would pass vacuously"
    missing = sorted(names - set(regime.__all__))
    assert not missing, f"plugins import names that regime does not export: {missing}"


def test_all_lists_only_names_that_resolve():
    assert sorted(regime.__all__) == sorted(set(regime.__all__))
    for name in regime.__all__:
        assert getattr(regime, name) is not None
    assert set(regime.__all__) <= set(dir(regime))


def test_plugin_sdk_names_are_exported():
    for name in ["PluginConfig", "EmptyConfig", "LearnedDetector", "LearnedConfig",
                 "SequenceModel", "HeadOutput", "DomainIO", "EpisodeSet", "Splits",
                 "FitContext", "derive_seed", "rng", "content_hash"]:
        assert name in regime.__all__


def test_results_read_api_names_resolve():
    from regime import results
    from regime.core.matrix import Cell

    assert {"StoredCell", "StoredEpisode", "Trace", "OpenLoopScores", "Run", "Benchmark",
            "load_cells", "read_traces", "read_openloop", "load_runs", "load_benchmarks",
            "provenance_notes", "superseded_notes"} <= set(results.__all__)
    assert all(getattr(results, name) is not None for name in results.__all__)
    assert results.StoredCell is not Cell  # the read type is named apart from the written one


def test_import_and_plugin_listing_do_not_load_torch():
    code = (
        "import sys, regime\n"
        "assert 'torch' not in sys.modules, 'import regime loaded torch'\n"
        "from regime.cli import app\n"
        "try:\n"
        "    app(['plugins', '--json'])\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        "assert 'torch' not in sys.modules, 'regime plugins loaded torch'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]


def test_unknown_attribute_is_an_attribute_error():
    try:
        regime.NoSuchThing  # noqa: B018
    except AttributeError as exc:
        assert "NoSuchThing" in str(exc)
    else:
        raise AssertionError("regime.NoSuchThing resolved")
