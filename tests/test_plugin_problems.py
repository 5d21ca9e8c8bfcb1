"""Plugin problems are visible from the command line (issue 11 item 7), and the framework
works without a domain's extra (issue 12 item 6)."""

import json
import subprocess
import sys

import pytest
from oneline import one_line_error
from typer.testing import CliRunner

from regime.cli import app
from regime.core.episode import visible_step
from regime.core.factory import make_plugin
from regime.core.registry import PluginError, load_registry

runner = CliRunner()

BROKEN = {"regime_foo": "raise ImportError('needs libfoo')\n"}

WRONG_KIND = """
from regime import Adapter, hookimpl


class Keep(Adapter):
    name = "keep"

    def step(self, belief, alarm):
        return {}


@hookimpl
def regime_register_detectors(register):
    register("keep", Keep)
"""


def matrix(tmp_path, detector: str, domain: str = "overcooked"):
    path = tmp_path / "m.yaml"
    protocol = "v1" if domain == "overcooked" else "single-switch"
    path.write_text(
        "name: m\nseeds: [0]\nepisodes_per_seed: 2\nhorizon: 70\nswitch_window: [30, 45]\n"
        "training: {train_episodes: 4, val_episodes: 4}\n"
        f"domains:\n  - {{name: {domain}, protocol: {protocol}}}\n"
        f"detectors:\n  - name: {detector}\n"
    )
    return path


def test_plugins_exits_0_and_shows_versions_when_all_is_well():
    result = runner.invoke(app, ["plugins", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert {r["version"] for r in rows if r["provider"] == "regime"} == {"0.1.0"}
    table = runner.invoke(app, ["plugins"])
    assert table.exit_code == 0 and "version" in table.stdout and "0.1.0" in table.stdout


def test_plugins_exits_1_with_a_broken_plugin(fake_dist):
    fake_dist("regime-foo", BROKEN, {"foo": "regime_foo"})
    result = runner.invoke(app, ["plugins", "--json"])
    assert result.exit_code == 1
    (row,) = [r for r in json.loads(result.stdout) if r["name"] == "foo"]
    assert row["version"] == "1.0" and row["provider"] == "regime-foo"
    assert row["status"].startswith("error: failed to import: ImportError: needs libfoo")
    table = runner.invoke(app, ["plugins"])
    assert table.exit_code == 1 and "regime-foo" in table.stdout


def test_plugins_exits_1_with_a_component_of_the_wrong_kind(fake_dist):
    fake_dist("regime-keep", {"regime_keep": WRONG_KIND}, {"keep": "regime_keep"})
    result = runner.invoke(app, ["plugins", "--json"])
    assert result.exit_code == 1
    (row,) = [r for r in json.loads(result.stdout) if r["name"] == "keep"]
    assert row["status"] == ("error: regime_keep:Keep is not a Detector subclass (registered "
                             "as a detector)")


def test_validate_and_run_name_the_failed_plugin_behind_an_unknown_name(fake_dist, tmp_path):
    fake_dist("regime-foo", BROKEN, {"foo": "regime_foo"})
    path = matrix(tmp_path, "foo")
    db = tmp_path / "out.db"
    for args in (["validate", str(path)], ["run", str(path), "--db", str(db)]):
        line = one_line_error(runner.invoke(app, args))
        assert line.startswith(
            f"{path}:10: detectors[0].name: unknown detector 'foo': plugin 'foo' (regime-foo 1.0) "
            "failed to import: ImportError: needs libfoo")
    assert not db.exists()


def test_validate_names_a_class_of_the_wrong_kind(fake_dist, tmp_path):
    fake_dist("regime-keep", {"regime_keep": WRONG_KIND}, {"keep": "regime_keep"})
    result = runner.invoke(app, ["validate", str(matrix(tmp_path, "keep"))])
    assert result.exit_code == 2
    assert "detector 'keep' from regime-keep 1.0: error: regime_keep:Keep is not a Detector " \
           "subclass" in result.stderr


# A Python whose import system cannot find ManiSkill or SAPIEN, as after
# `pip install regime[overcooked]`: every regime command runs through it.
WITHOUT_MANISKILL = """
import importlib.abc, sys

class Missing(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in ("mani_skill", "sapien"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, Missing())
from regime.cli import app
try:
    app(sys.argv[1:])
finally:
    assert not {"mani_skill", "sapien"} & set(sys.modules)
"""


def without_maniskill(*args, cwd):
    return subprocess.run([sys.executable, "-c", WITHOUT_MANISKILL, *args], capture_output=True,
                          text=True, cwd=cwd)


def test_the_framework_works_without_maniskill(tmp_path):
    result = without_maniskill("plugins", "--json", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    rows = {(r["kind"], r["name"]): r for r in json.loads(result.stdout)}
    expected = ("unavailable: needs the regime[maniskill] extra (pip install "
                "'regime[maniskill]'); not installed: mani-skill, sapien")
    assert rows["domain", "maniskill"]["status"] == expected
    assert rows["partner", "helper"]["status"] == expected
    assert rows["domain", "overcooked"]["status"] == "ok"
    assert rows["detector", "gru"]["status"] == "ok"

    result = without_maniskill("validate", str(matrix(tmp_path, "oracle", "maniskill")),
                               cwd=tmp_path)
    assert result.returncode == 2
    assert "domains[0].name: domain 'maniskill' from regime 0.1.0: " + expected in result.stderr

    path = matrix(tmp_path, "oracle")
    result = without_maniskill("validate", str(path), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    db = tmp_path / "o.db"
    result = without_maniskill("run", str(path), "--db", str(db), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "2 episodes run" in result.stdout


def test_a_matrix_without_adapter_or_backbone_uses_the_registered_defaults(fake_dist, tmp_path):
    """With two adapters marked default, a matrix naming none cannot be resolved: validate says
    which field to set, in one line, exit 2; naming one resolves it."""
    second = WRONG_KIND.replace("regime_register_detectors", "regime_register_adapters")
    second = second.replace('register("keep", Keep)', 'register("keep", Keep, default=True)')
    fake_dist("regime-keep", {"regime_keep": second}, {"keep": "regime_keep"})
    path = matrix(tmp_path, "oracle")
    line = one_line_error(runner.invoke(app, ["validate", str(path)]))
    assert line.endswith("adapter: 2 plugins register a default adapter: belief (regime), keep "
                         "(regime-keep); expected adapter: {name: NAME}"), line
    path.write_text(path.read_text() + "adapter: {name: belief}\n")
    assert runner.invoke(app, ["validate", str(path)]).exit_code == 0


FUTURE_SEER = """
import numpy as np
from regime import Detector, DetectorOutput, PluginConfig, hookimpl


class Config(PluginConfig):
    lead: int = 2


class Seer(Detector):
    name = "seer"
    Config = Config
    privileged = True
    calibrated = False
    role = "oracle"

    def __init__(self, config, domain):
        super().__init__(config, domain)
        self.truth_delay = -config.lead  # reads the type of step t + lead

    def reset(self, context):
        self.types = context.domain.partner_types

    def step(self, obs, partner_action, truth=None):
        probs = np.zeros(len(self.types))
        probs[self.types.index(truth.partner_type)] = 1.0
        return DetectorOutput(type_probs=probs, switch_prob=0.0, predicted_action=None)


@hookimpl
def regime_register_detectors(register):
    register("seer", Seer)
"""


def test_a_control_that_would_see_the_future_is_refused(fake_dist, tmp_path):
    """A privileged detector whose truth_delay is negative would read the partner's type
    before the switch (latency -2, 100% detected): validate names the field, and a run that
    skips validation (an API caller) fails the cell instead of storing its rows."""
    fake_dist("regime-seer", {"regime_seer": FUTURE_SEER}, {"seer": "regime_seer"})
    path = matrix(tmp_path, "seer")
    line = one_line_error(runner.invoke(app, ["validate", str(path)]))
    assert "detectors[0].params: detector 'seer': truth_delay must be None or an integer >= 0" \
        in line and "got -2" in line
    with pytest.raises(PluginError, match="truth_delay must be None"):
        make_plugin("detector", {"name": "seer"}, load_registry(), None)
    with pytest.raises(ValueError, match="step still to come"):
        visible_step(10, -2)


EXITS = {"regime_quits": "import sys\n\nsys.exit('regime_quits needs a licence server')\n"}

HALF_REGISTERED = """
from regime import Detector, hookimpl


class Half(Detector):
    name = "half"


@hookimpl
def regime_register_detectors(register):
    register("half", Half)
    raise RuntimeError("second half missing")
"""

LAZY_WRONG_KIND = """
from regime import hookimpl


def not_a_detector():
    return None


@hookimpl
def regime_register_detectors(register):
    register("lazy", "regime_lazy:not_a_detector")
"""


def test_a_plugin_that_exits_at_import_ends_only_itself(fake_dist, tmp_path):
    fake_dist("regime-quits", EXITS, {"quits": "regime_quits"})
    result = runner.invoke(app, ["plugins", "--json"])
    assert result.exit_code == 1, result.output  # broken, listed, and every other row shown
    rows = json.loads(result.stdout)
    (row,) = [r for r in rows if r["name"] == "quits"]
    assert row["provider"] == "regime-quits"
    assert row["status"].startswith("error: failed to import: SystemExit: regime_quits needs")
    assert {"oracle", "no-detect"} <= {r["name"] for r in rows if r["status"] == "ok"}
    path = matrix(tmp_path, "oracle")
    assert runner.invoke(app, ["validate", str(path)]).exit_code == 0
    db = tmp_path / "o.db"
    result = runner.invoke(app, ["run", str(path), "--db", str(db)])
    assert result.exit_code == 0, result.output
    assert runner.invoke(app, ["table", "--db", str(db)]).exit_code == 0


def test_a_registration_hook_that_raises_leaves_nothing_registered(fake_dist, tmp_path):
    fake_dist("regime-half", {"regime_half": HALF_REGISTERED}, {"half": "regime_half"})
    registry = load_registry()
    assert "half" not in registry.names("detector")
    assert any("second half missing" in p for p in registry.problems())
    line = one_line_error(runner.invoke(app, ["validate", str(matrix(tmp_path, "half"))]))
    assert "unknown detector 'half'" in line and "failed to register" in line


LAZY = "lazy"


def test_plugins_check_imports_every_lazy_target(fake_dist):
    fake_dist("regime-lazy", {"regime_lazy": LAZY_WRONG_KIND}, {"lazy": "regime_lazy"})
    listed = runner.invoke(app, ["plugins", "--json"])
    (row,) = [r for r in json.loads(listed.stdout) if r["kind"] == "detector" and r["name"] == LAZY]
    assert row["status"] == "ok" and listed.exit_code == 0  # lazy: not imported yet
    checked = runner.invoke(app, ["plugins", "--json", "--check"])
    assert checked.exit_code == 1
    rows = json.loads(checked.stdout)
    (row,) = [r for r in rows if r["kind"] == "detector" and r["name"] == LAZY]
    assert row["status"] == ("error: regime_lazy:not_a_detector is not a Detector subclass "
                             "(registered as a detector)")
