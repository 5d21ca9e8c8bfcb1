"""docs/plugins.md's worked example, installed into a temporary environment and used."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

DOC = REPO / "docs" / "plugins.md"


def code_block(label: str) -> str:
    """The fenced block that follows the line naming `label` in the doc."""
    text = DOC.read_text()
    match = re.search(rf"`{re.escape(label)}`:\n\n```\w+\n(.*?)```", text, re.S)
    assert match, f"docs/plugins.md lost its {label} block"
    return match.group(1)


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory):
    """A fresh venv that sees regime (through a .pth) and has only the example installed."""
    root = tmp_path_factory.mktemp("plugin-env")
    package = root / "regime-cusum"
    package.mkdir()
    (package / "pyproject.toml").write_text(code_block("pyproject.toml"))
    (package / "regime_cusum.py").write_text(code_block("regime_cusum.py"))
    env = root / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True)
    site = next((env / "lib").glob("python3*/site-packages"))
    parent = next(p for p in sys.path if p.endswith("site-packages") and Path(p).is_dir())
    # addsitedir also runs the parent's .pth files (the editable install's import hook)
    (site / "regime-parent.pth").write_text(f"import site; site.addsitedir({parent!r})\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(env / "bin" / "python"), "install", "-q",
         "--no-deps", "--no-build-isolation", "--no-index", str(package)],
        check=True, capture_output=True,
    )
    return env / "bin" / "python"


def regime(python: Path, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(python), "-m", "regime.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_example_plugin_is_discovered_with_its_provider(plugin_env):
    result = regime(plugin_env, "plugins", "--json")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    (cusum,) = [r for r in rows if r["kind"] == "detector" and r["name"] == "cusum"]
    assert cusum["provider"] == "regime-cusum"
    assert cusum["status"] == "ok"
    assert any(r["name"] == "oracle" and r["provider"] == "regime" for r in rows)


def test_example_plugin_is_not_visible_without_install():
    result = regime(Path(sys.executable), "plugins", "--json")
    assert not any(r["name"] == "cusum" for r in json.loads(result.stdout))


def test_example_plugin_runs_in_a_matrix(plugin_env, tmp_path):
    matrix = tmp_path / "cusum.yaml"
    matrix.write_text(
        "name: cusum-demo\nseeds: [0]\nepisodes_per_seed: 2\nhorizon: 70\n"
        "switch_window: [30, 45]\ntraining: {train_episodes: 4, val_episodes: 4}\n"
        "domains:\n  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}\n"
        "detectors:\n  - {name: cusum, params: {drift: 0.5}}\n  - name: oracle\n"
    )
    db = tmp_path / "cusum.db"
    result = regime(plugin_env, "run", str(matrix), "--db", str(db), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    result = regime(plugin_env, "table", "--db", str(db), "--format", "json")
    assert result.returncode == 0, result.stderr
    methods = {row["Method"] for row in json.loads(result.stdout)}
    assert {"cusum", "oracle"} <= methods
