"""The public API is the SDK: complete for what the built-in plugins use, and cheap to import."""

import ast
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
