"""docs/plugins.md stays true: its two example packages are installed into a temporary
environment and used (a matrix, the conformance kit through pytest), its tables match the
code, and each "When it breaks" message is what a user actually sees."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from oneline import one_line_error
from typer.testing import CliRunner

from regime.cli import app
from regime.core.benchmarks.speed import resolve_info
from regime.core.matrix import Training
from regime.core.registry import load_registry
from regime.core.training import LearnedConfig

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "plugins.md"
TEXT = DOC.read_text()
runner = CliRunner()


def files() -> dict[str, str]:
    """Every fenced block that follows a line naming a file: the example packages."""
    found = re.findall(r"^`([\w./-]+)`:\n\n```\w+\n(.*?)```", TEXT, re.S | re.M)
    return dict(found)


FILES = files()
PACKAGES = ("regime-cusum", "regime-lstm")
LSTM_INIT = FILES["regime-lstm/regime_lstm/__init__.py"]
LSTM = FILES["regime-lstm/regime_lstm/detector.py"]
CONTEXT = FILES["regime-lstm/regime_lstm/context.py"]  # the privileged example


def test_the_doc_holds_both_complete_packages():
    for package, module in (("regime-cusum", "regime_cusum"), ("regime-lstm", "regime_lstm")):
        for name in ("pyproject.toml", f"{module}/__init__.py", f"{module}/detector.py"):
            assert f"{package}/{name}" in FILES, f"docs/plugins.md lost {package}/{name}"
    assert "regime-lstm/regime_lstm/context.py" in FILES
    assert "regime-lstm/tests/test_lstm.py" in FILES


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory):
    """A fresh venv with only the examples installed, and the folder holding them."""
    root = tmp_path_factory.mktemp("plugin-env")
    for path, text in FILES.items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_text(text)
    return venv_with(root, *(str(root / p) for p in PACKAGES)), root


def venv_with(root: Path, *packages: str) -> Path:
    """The python of a fresh venv in `root` that sees regime (through a .pth) and has only
    `packages` (pip arguments) installed."""
    env = root / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True)
    site = next((env / "lib").glob("python3*/site-packages"))
    parent = next(p for p in sys.path if p.endswith("site-packages") and Path(p).is_dir())
    # addsitedir also runs the parent's .pth files (the editable install's import hook)
    (site / "regime-parent.pth").write_text(f"import site; site.addsitedir({parent!r})\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(env / "bin" / "python"), "install", "-q",
         "--no-deps", "--no-build-isolation", "--no-index", *packages],
        check=True, capture_output=True,
    )
    return env / "bin" / "python"


def regime(python: Path, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(python), "-m", "regime.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_examples_are_discovered_with_their_providers(plugin_env):
    python, _ = plugin_env
    result = regime(python, "plugins", "--json")
    assert result.returncode == 0, result.stderr
    rows = {(r["kind"], r["name"]): r for r in json.loads(result.stdout)}
    for name, provider in (("cusum", "regime-cusum"), ("lstm", "regime-lstm"),
                           ("lstm-context", "regime-lstm")):
        assert rows["detector", name]["provider"] == provider
        assert rows["detector", name]["version"] == "0.1.0"
        assert rows["detector", name]["status"] == "ok"
    assert rows["detector", "oracle"]["provider"] == "regime"


def test_example_hooks_import_neither_their_classes_nor_torch(plugin_env):
    python, _ = plugin_env
    code = ("import sys\nfrom regime.core.registry import load_registry\nload_registry()\n"
            "loaded = {'regime_cusum.detector', 'regime_lstm.detector', "
            "'regime_lstm.context', 'torch'} & "
            "set(sys.modules)\nassert not loaded, loaded\n")
    result = subprocess.run([str(python), "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_examples_are_not_visible_without_install():
    result = regime(Path(sys.executable), "plugins", "--json")
    names = {r["name"] for r in json.loads(result.stdout)}
    assert not {"cusum", "lstm"} & names


def test_examples_run_in_a_matrix(plugin_env, tmp_path):
    python, _ = plugin_env
    matrix = tmp_path / "examples.yaml"
    matrix.write_text(
        "name: examples\nseeds: [0]\nepisodes_per_seed: 2\nhorizon: 70\n"
        "switch_window: [30, 45]\ntraining: {train_episodes: 4, val_episodes: 4, epochs: 1}\n"
        "domains:\n  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}\n"
        "detectors:\n  - {name: cusum, params: {drift: 0.5}}\n"
        "  - {name: lstm, params: {hidden: 16}}\n  - {name: lstm-context, params: {hidden: 16}}\n"
        "  - name: oracle\n"
    )
    db = tmp_path / "examples.db"
    result = regime(python, "run", str(matrix), "--db", str(db), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    result = regime(python, "table", "--db", str(db), "--format", "json")
    assert result.returncode == 0, result.stderr
    methods = {row["Method"] for row in json.loads(result.stdout)}
    assert {"cusum", "lstm", "lstm-context†", "oracle"} <= methods  # †: privileged


# two synthetic domains x untrained and fitted x seven probes; generalisation is n/a (a
# skipped test) untrained, and so is a privileged detector's label-access probe (it receives
# Truth by design)
@pytest.mark.parametrize("case, summary", [
    ("TestLSTM", r"\b26 passed, 2 skipped in\b"),
    ("TestContextLSTM", r"\b22 passed, 6 skipped in\b"),
])
def test_the_examples_pass_the_conformance_kit_through_pytest(plugin_env, case, summary):
    python, root = plugin_env
    result = subprocess.run(
        [str(python), "-m", "pytest", "-q", "-p", "no:cacheprovider",
         f"tests/test_lstm.py::{case}"],
        capture_output=True, text=True, cwd=root / "regime-lstm",
    )
    assert result.returncode == 0, result.stdout[-3000:]
    assert re.search(summary, result.stdout), result.stdout[-2000:]


def doc_table(title: str) -> list[list[str]]:
    """The rows of the first Markdown table after the line that starts with `title`."""
    start = TEXT.index(title)
    rows = re.findall(r"^\|(.+)\|$", TEXT[start:].split("\n\n", 2)[1], re.M)
    return [[cell.strip().strip("`") for cell in row.split("|")] for row in rows[2:]]


def test_domain_info_table_matches_the_builtin_domains():
    registry = load_registry()
    infos = {name: resolve_info(registry, name) for name in ("maniskill", "overcooked")}
    for field, *values in doc_table("A detector receives its domain's `DomainInfo`"):
        for info, shown in zip(infos.values(), values, strict=True):
            actual = getattr(info, field)
            expected = ", ".join(actual) if isinstance(actual, tuple) else str(actual)
            assert shown == expected, (info.name, field)


@pytest.mark.parametrize("model, title", [
    (LearnedConfig, "Options of `LearnedConfig`"),
    (Training, "The matrix's `training:` section"),
])
def test_option_tables_list_every_field_with_its_default(model, title):
    rows = {row[0]: row[1] for row in doc_table(title)}
    assert set(rows) == set(model.model_fields)
    for name, info in model.model_fields.items():
        default = info.default
        shown = str(default) if not isinstance(default, str) else default
        assert rows[name] == shown, name


def install_lstm(fake_dist, detector: str = LSTM, init: str = LSTM_INIT,
                 context: str = CONTEXT):
    fake_dist("regime-lstm", {"regime_lstm/__init__": init, "regime_lstm/detector": detector,
                              "regime_lstm/context": context},
              {"lstm": "regime_lstm"}, version="0.1.0")


def mistake(source: str, old: str, new: str) -> str:
    assert old in source, f"the doc's example no longer contains {old!r}"
    return source.replace(old, new)


def validate_line(tmp_path, params: str = "{hidden: 16}") -> str:
    matrix = tmp_path / "m.yaml"
    matrix.write_text(
        "name: m\nseeds: [0]\nepisodes_per_seed: 2\nhorizon: 70\n"
        "switch_window: [30, 45]\ntraining: {train_episodes: 4, val_episodes: 4}\n"
        "domains:\n  - {name: overcooked, protocol: v1}\n"
        f"detectors:\n  - {{name: lstm, params: {params}}}\n"
    )
    return one_line_error(runner.invoke(app, ["validate", str(matrix)]))


def quoted(text: str) -> bool:
    """The doc shows `text` (inline code may wrap across lines)."""
    return re.sub(r"\s+", " ", text) in re.sub(r"\s+", " ", TEXT)


def test_when_it_breaks_a_failed_import(fake_dist, tmp_path):
    install_lstm(fake_dist, init="import lstm_cuda_kernels\n" + LSTM_INIT)
    line = validate_line(tmp_path)
    shown = ("detectors[0].name: unknown detector 'lstm': plugin 'lstm' (regime-lstm 0.1.0) "
             "failed to import: ModuleNotFoundError: No module named 'lstm_cuda_kernels'")
    assert shown in line and quoted(shown)


@pytest.mark.parametrize("detector, init, shown", [
    (mistake(LSTM, 'name = "lstm"', 'name = "LSTM"'), LSTM_INIT,
     "detectors[0].name: detector 'lstm' from regime-lstm 0.1.0: registered as 'lstm' but "
     "regime_lstm.detector:LSTMDetector has name = 'LSTM'"),
    (LSTM, mistake(LSTM_INIT, ":LSTMDetector", ":LSTMHead"),
     "detectors[0].name: detector 'lstm' from regime-lstm 0.1.0: "
     "regime_lstm.detector:LSTMHead is not a Detector subclass (registered as a detector)"),
], ids=["name", "kind"])
def test_when_it_breaks_registration(fake_dist, tmp_path, detector, init, shown):
    install_lstm(fake_dist, detector, init)
    line = validate_line(tmp_path)
    assert line.endswith(shown) and quoted(shown)


def test_when_it_breaks_a_typo_in_params(fake_dist, tmp_path):
    install_lstm(fake_dist)
    line = validate_line(tmp_path, "{hiden: 16}")
    shown = "m.yaml:10: detectors[0].params.hiden: unknown field (not allowed here)"
    assert line.endswith(shown) and quoted(shown)


@pytest.mark.parametrize("old, new, probe, shown", [
    (".squeeze(-1)", "", "shapes",
     "model forward: switch_logits has shape (2, 200, 1); expected (2, 200)"),
    ("        super().__init__(io)  # keeps self.io, the domain's input embedding and output "
     "heads\n", "", "shapes",
     "raised AttributeError: cannot assign module before Module.__init__() call"),
], ids=["switch-logits-shape", "no-super-init"])
def test_when_it_breaks_audit(fake_dist, old, new, probe, shown):
    install_lstm(fake_dist, mistake(LSTM, old, new))
    result = runner.invoke(app, ["audit", "lstm", "--domain", "discrete", "--format", "json"])
    assert result.exit_code == 1
    (row,) = [r for r in json.loads(result.stdout)
              if r["probe"] == probe and r["state"] == "untrained"]
    assert row["result"] == "fail" and row["detail"] == shown
    assert quoted(shown)


def test_when_it_breaks_a_privileged_model_without_context(fake_dist):
    install_lstm(fake_dist, context=mistake(CONTEXT, "types=None, context=None", "types=None"))
    result = runner.invoke(app, ["audit", "lstm-context", "--domain", "discrete", "--format",
                                 "json"])
    assert result.exit_code == 1
    rows = {(r["probe"], r["state"]): r for r in json.loads(result.stdout)}
    shown = ("raised TypeError: ContextLSTMHead.forward() got an unexpected keyword argument "
             "'context'")
    assert rows["shapes", "untrained"]["detail"] == shown and quoted(shown)
    fitted = [r for (_, state), r in rows.items() if state == "fitted" and r["result"] != "n/a"]
    assert fitted and all(r["result"] == "fail" and r["detail"] == shown for r in fitted)
