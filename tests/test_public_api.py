"""The public API is the SDK: complete for what the built-in plugins use, and cheap to import."""

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import regime

REPO = Path(__file__).resolve().parent.parent


def core_imports() -> set[tuple[str, str]]:
    """(module, name) for every `from regime.core... import name` under plugins/."""
    found = set()
    for path in (REPO / "plugins").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("regime.core"):
                found |= {(node.module, alias.name) for alias in node.names}
    return found


def test_every_name_the_builtin_plugins_take_from_core_is_exported():
    imports = core_imports()
    assert imports, "the scan found no imports: it would pass vacuously"
    missing = []
    for module, name in sorted(imports):
        obj = getattr(importlib.import_module(module), name, None)
        if obj is None:  # `from regime.core import stats`: a submodule
            obj = importlib.import_module(f"{module}.{name}")
        if getattr(regime, name, None) is not obj:
            missing.append(f"{module}.{name}")
    assert not missing, f"not exported from regime: {missing}"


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
