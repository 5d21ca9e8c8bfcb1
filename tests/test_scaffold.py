"""`regime new KIND NAME`: each generated package installs (`pip install -e`) into one fresh
environment, is ruff clean, passes its own tests (the detector also `regime audit`), and its
README's matrix validates."""

import re
import subprocess
import sys

import pytest
from oneline import one_line_error
from test_plugin_docs import regime, venv_with
from typer.testing import CliRunner

from regime.cli import app

runner = CliRunner()
NAMES = {"detector": "tiny-det", "domain": "tiny-world", "metric": "tiny-count"}


@pytest.fixture(scope="module")
def scaffolded(tmp_path_factory):
    """The python of a venv with the three generated packages installed, and their folder."""
    root = tmp_path_factory.mktemp("scaffold")
    for kind, name in NAMES.items():
        result = runner.invoke(app, ["new", kind, name, "--into", str(root)])
        assert result.exit_code == 0, result.output
    editable = [arg for name in NAMES.values() for arg in ("-e", str(root / f"regime-{name}"))]
    return venv_with(root, *editable), root


def test_generated_code_is_ruff_clean(scaffolded):
    _, root = scaffolded
    result = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache",
                             "--extend-exclude", "env", str(root)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout


@pytest.mark.parametrize("kind, summary", [
    # the kit's probes; those that need training are n/a (skipped) for a non-learned detector
    ("detector", r"\b\d+ passed, \d+ skipped in\b"),
    ("domain", r"\b2 passed in\b"),
    ("metric", r"\b1 passed in\b"),
])
def test_generated_packages_pass_their_own_tests(scaffolded, kind, summary):
    python, root = scaffolded
    result = subprocess.run(
        [str(python), "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider",
         f"regime-{NAMES[kind]}"], capture_output=True, text=True, cwd=root,
    )
    assert result.returncode == 0, result.stdout[-3000:]
    assert re.search(summary, result.stdout), result.stdout[-2000:]


def test_generated_detector_passes_audit(scaffolded):
    python, _ = scaffolded
    result = regime(python, "audit", NAMES["detector"])
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("kind", NAMES)
def test_the_readme_matrix_validates(scaffolded, kind, tmp_path):
    python, root = scaffolded
    readme = (root / f"regime-{NAMES[kind]}" / "README.md").read_text()
    (matrix,) = re.findall(r"```yaml\n(.*?)```", readme, re.S)
    (tmp_path / "m.yaml").write_text(matrix)
    result = regime(python, "validate", str(tmp_path / "m.yaml"))
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("name", ["Tiny", "tiny_det", "tiny-", "9tiny", "tiny--det"])
def test_an_invalid_name_is_one_line(name, tmp_path):
    result = runner.invoke(app, ["new", "detector", name, "--into", str(tmp_path)])
    assert one_line_error(result).startswith(f"invalid name {name!r}")
    assert not list(tmp_path.iterdir())


def test_an_existing_folder_is_never_overwritten(tmp_path):
    (tmp_path / "regime-tiny").mkdir()
    (tmp_path / "regime-tiny" / "keep.txt").write_text("mine")
    result = runner.invoke(app, ["new", "metric", "tiny", "--into", str(tmp_path)])
    assert one_line_error(result).endswith("already exists; not overwriting it")
    assert [p.name for p in (tmp_path / "regime-tiny").iterdir()] == ["keep.txt"]
