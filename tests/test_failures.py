"""Failing cells are isolated: small broken detectors (installed as a plugin distribution,
as a third party's would be) fail at a known stage, episode and step; every other cell runs
to the same rows as without them, with one worker or two; a rerun retries the failed ones."""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import sqlite_utils
from kit import OVERCOOKED
from runs import SMALL_MATRIX, stored_rows
from typer.testing import CliRunner

from regime import DetectorOutput
from regime.cli import app
from regime.core.episode import output_problem
from regime.core.registry import load_registry
from regime.core.runner import run_matrix

BROKEN = '''
import numpy as np

from regime import Detector, DetectorOutput, hookimpl


class _Counting(Detector):
    calibrated = False

    def reset(self, context):
        self.k = len(context.domain.partner_types)
        self.seed = context.seed
        self.t = 0

    def output(self, score=0.0, probs=None):
        self.t += 1
        return DetectorOutput(switch_prob=score,
                              type_probs=np.full(self.k, 1.0 / self.k) if probs is None else probs)


class RaisesAt10(_Counting):
    name = "raises-at-10"

    def step(self, obs, partner_action, truth=None):
        if self.t == 10:
            raise RuntimeError("boom at step 10")
        return self.output()


class NanScore(_Counting):
    """Uncalibrated: a NaN would otherwise be stored as "never alarms"."""

    name = "nan-score"

    def step(self, obs, partner_action, truth=None):
        return self.output(float("nan") if self.t >= 5 else 0.0)


class ShortTypes(_Counting):
    """Two type probabilities in a five-type domain."""

    name = "short-types"

    def step(self, obs, partner_action, truth=None):
        return self.output(probs=np.array([0.5, 0.5]))


class OddSeeds(_Counting):
    """Fails only in episodes with an odd seed: the others are valid and kept."""

    name = "odd-seeds"

    def step(self, obs, partner_action, truth=None):
        if self.seed % 2 and self.t == 3:
            raise ValueError("odd seed")
        return self.output()


class FitFails(_Counting):
    name = "fit-fails"
    calibrated = True

    def fit(self, data, fit):
        raise ValueError("cannot fit on " + str(len(data.train)) + " episodes")

    def step(self, obs, partner_action, truth=None):
        return self.output()


class CalibrationNan(_Counting):
    name = "calibration-nan"
    calibrated = True

    def step(self, obs, partner_action, truth=None):
        return self.output(float("nan") if self.t == 7 else 0.0)


class Dies(_Counting):
    """Kills its worker process (as a segfault or the OOM killer would)."""

    name = "dies"

    def step(self, obs, partner_action, truth=None):
        if self.t == 2:
            import os

            os._exit(3)
        return self.output()


@hookimpl
def regime_register_detectors(register):
    for cls in (RaisesAt10, NanScore, ShortTypes, OddSeeds, FitFails, CalibrationNan, Dies):
        register(cls.name, cls)
'''

MATRIX = """\
name: broken
seeds: [0]
episodes_per_seed: 4
horizon: 60
switch_window: [20, 40]
training: {train_episodes: 2, val_episodes: 2, epochs: 1}
traces: {episodes: 1}
domains:
  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: no-detect
  - name: raises-at-10
  - name: oracle
  - name: nan-score
  - name: short-types
  - name: odd-seeds
  - name: fit-fails
  - name: calibration-nan
"""
HEALTHY = {"no-detect", "oracle"}
# detector -> (stage, episode, step, cause fragment) of its first failure
EXPECTED = {
    "raises-at-10": ("episode", 0, 10, "step 10: RuntimeError: boom at step 10"),
    "nan-score": ("episode", 0, 5, "step 5: switch_prob is nan; expected a finite number"),
    "short-types": ("episode", 0, 0, "type_probs has shape (2,); expected (5,)"),
    "fit-fails": ("fit", None, None, "ValueError: cannot fit on 2 episodes"),
    "calibration-nan": ("calibration", 0, 7, "step 7: switch_prob is nan"),
}


@pytest.fixture
def broken_plugin(fake_dist):
    fake_dist("regime-broken", {"broken_detectors": BROKEN}, {"broken": "broken_detectors"})
    return load_registry()


def rows(db_path, detectors):
    db = sqlite_utils.Database(db_path)
    hashes = [r["hash"] for r in db["cells"].rows_where("detector in ({})".format(
        ",".join("?" * len(detectors))), list(detectors), order_by="hash")]
    return stored_rows(db_path, hashes)


@pytest.fixture(scope="module")
def healthy_reference(tmp_path_factory):
    """The healthy cells alone, without any broken neighbour."""
    root = tmp_path_factory.mktemp("healthy")
    matrix = root / "healthy.yaml"
    matrix.write_text(MATRIX.split("  - name: raises-at-10\n")[0] + "  - name: oracle\n")
    run_matrix(matrix, root / "h.db", workers=1)
    return rows(root / "h.db", HEALTHY)


@pytest.mark.parametrize("workers", [1, 2])
def test_broken_cells_fail_alone_and_the_rest_is_stored(
    workers, broken_plugin, healthy_reference, tmp_path
):
    matrix = tmp_path / "broken.yaml"
    matrix.write_text(MATRIX)
    db = tmp_path / "b.db"
    summary = run_matrix(matrix, db, workers=workers, registry=broken_plugin)
    failed = {f.cell.detector: f for f in summary.failed}
    assert set(failed) == set(EXPECTED) | {"odd-seeds"}
    for detector, (stage, episode, step, cause) in EXPECTED.items():
        got = failed[detector]
        assert (got.stage, got.episode, got.step) == (stage, episode, step), detector
        assert cause in got.cause, (detector, got.cause)
    assert "ValueError: odd seed" in failed["odd-seeds"].cause
    assert [f.cell.detector for f in summary.failed] == [
        d for d in ("raises-at-10", "nan-score", "short-types", "odd-seeds", "fit-fails",
                    "calibration-nan")]  # matrix order, whatever finished first
    # the healthy cells hold exactly the rows they have without broken neighbours
    assert rows(db, HEALTHY) == healthy_reference
    store = sqlite_utils.Database(db)
    status = {r["detector"]: r["status"] for r in store["cells"].rows}
    assert {d for d, s in status.items() if s == "done"} == HEALTHY
    assert {d for d, s in status.items() if s == "failed"} == set(failed)
    # episodes that did run in a failed cell are kept (odd-seeds: the even-seed ones)
    odd = store.execute("select e.seed from episodes e join cells c on c.hash = e.cell_hash "
                        "where c.detector = 'odd-seeds'").fetchall()
    assert odd and all(seed % 2 == 0 for (seed,) in odd)
    failures = list(store["failures"].rows)
    assert all("Traceback" in f["traceback"] for f in failures)
    assert any("boom at step 10" in f["traceback"] for f in failures)
    (run,) = store["runs"].rows
    assert run["status"] == "failed"
    # a rerun retries the failed cells (and only those), and they fail again the same way
    again = run_matrix(matrix, db, workers=workers, registry=broken_plugin)
    assert [(f.cell.detector, f.stage, f.episode, f.step) for f in again.failed] == \
        [(f.cell.detector, f.stage, f.episode, f.step) for f in summary.failed]
    assert again.episodes_run == 0
    assert rows(db, HEALTHY) == healthy_reference


def test_failed_cells_are_left_out_of_tables(broken_plugin, tmp_path):
    """A failed cell's surviving episodes are a biased subset: tables never show them."""
    from regime import results

    matrix = tmp_path / "broken.yaml"
    matrix.write_text(MATRIX)
    db = tmp_path / "b.db"
    run_matrix(matrix, db, workers=1, registry=broken_plugin)
    shown = {c.detector for c in results.load_cells(sqlite_utils.Database(db))}
    assert shown == HEALTHY


def test_cli_summarises_failed_cells_and_exits_1(broken_plugin, tmp_path):
    matrix = tmp_path / "broken.yaml"
    matrix.write_text(MATRIX)
    db = tmp_path / "c.db"
    result = CliRunner().invoke(app, ["run", str(matrix), "--db", str(db)])
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    start = next(i for i, line in enumerate(lines) if "cells failed" in line)
    assert lines[start].startswith("6 of 8 cells failed")
    listed = lines[start + 1:]
    assert len(listed) == 6
    assert "  raises-at-10 on overcooked, seed 0: episode, episode 0: step 10: RuntimeError: " \
        "boom at step 10 (4 tasks failed)" in listed
    assert any(line.startswith("  fit-fails on overcooked, seed 0: fit: ValueError")
               for line in listed)
    assert any(line.startswith("  calibration-nan on overcooked, seed 0: calibration, "
                               "validation episode 0: step 7: switch_prob is nan")
               for line in listed)
    stored = sqlite_utils.Database(db)["episodes"].count  # healthy cells + odd-seeds' even
    assert stored > 8
    assert result.stdout.startswith(f"run 1: 8 cells, {stored} episodes run, 0 already stored")


def test_a_dying_worker_fails_only_the_task_that_kills_it(broken_plugin, tmp_path):
    """A worker process that dies breaks the pool and loses every task on it: the lost
    tasks are retried, one lost twice runs alone, and only the task that kills even its own
    worker is reported failed (stage "worker"); the oracle's episodes, which shared the pool
    with it, are all stored."""
    matrix = tmp_path / "dies.yaml"
    matrix.write_text(MATRIX.split("  - name: raises-at-10\n")[0].replace(
        "episodes_per_seed: 4", "episodes_per_seed: 2") + "  - name: oracle\n  - name: dies\n")
    db = tmp_path / "d.db"
    summary = run_matrix(matrix, db, workers=2, registry=broken_plugin)
    assert {f.cell.detector for f in summary.failed} == {"dies"}
    (failed,) = summary.failed
    assert failed.stage == "worker" and failed.episode in (0, 1) and failed.count == 2
    assert "BrokenProcessPool" in failed.cause and "alone in a pool of its own" in failed.cause
    store = sqlite_utils.Database(db)
    status = {c["detector"]: c["status"] for c in store["cells"].rows}
    assert status == {"no-detect": "done", "oracle": "done", "dies": "failed"}
    for detector in ("no-detect", "oracle"):
        assert store.execute("select count(*) from episodes e join cells c on c.hash = "
                             "e.cell_hash where c.detector = ?", [detector]).fetchone()[0] == 2


def _children(pid: int) -> set[int]:
    found = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        found |= {int(c) for c in (task / "children").read_text().split()}
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_workers_exit_when_regime_run_is_killed(tmp_path):
    """kill -9 of the parent alone: its pool workers (and the manager) end within seconds
    instead of computing for nobody."""
    matrix = tmp_path / "m.yaml"
    matrix.write_text(SMALL_MATRIX.replace("episodes_per_seed: 3", "episodes_per_seed: 400"))
    proc = subprocess.Popen([sys.executable, "-m", "regime.cli", "run", str(matrix), "--db",
                             str(tmp_path / "m.db"), "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        workers: set[int] = set()
        while len(workers) < 3 and time.monotonic() < deadline:  # the manager and two workers
            time.sleep(0.5)
            workers = _children(proc.pid)
        assert len(workers) >= 3, "the run never started its workers"
        time.sleep(2)
    finally:
        proc.kill()
        proc.wait()
    deadline = time.monotonic() + 20
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.5)
    left = [w for w in workers if _alive(w)]
    cmds = [Path(f"/proc/{w}/cmdline").read_bytes()[-120:] for w in left]
    for w in left:
        os.kill(w, 9)
    assert not left, f"workers {left} outlived their parent: {cmds}"


@pytest.mark.parametrize(("types", "action", "problem"), [
    ([0.5, 0.5, 0, 0, 0], [0.0] * 6, None),
    ([0.5, 0.5, float("nan"), 0, 0], None, "type_probs [0.5, 0.5, nan, 0.0, 0.0] is not finite"),
    ([float("inf"), 0, 0, 0, 0], None, "type_probs [inf, 0.0, 0.0, 0.0, 0.0] is not finite"),
    ([1.2, -0.2, 0, 0, 0], None,
     "type_probs [1.2, -0.2, 0.0, 0.0, 0.0] is not a probability vector (sum 1)"),
    ([0.5, 0.6, 0, 0, 0], None,
     "type_probs [0.5, 0.6, 0.0, 0.0, 0.0] is not a probability vector (sum 1.1)"),
    ([0.2] * 5, [0.0] * 5 + [float("-inf")], "action_pred is not finite"),
    ([0.2] * 5, [0.0] * 4, "action_pred has shape (4,); expected (6,)"),
])
def test_every_step_output_is_checked(types, action, problem):
    output = DetectorOutput(0.5, np.array(types),
                            None if action is None else np.array(action))
    assert output_problem(output, OVERCOOKED) == problem
