"""The runner on a real domain: resume after a kill, independence from worker count."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import sqlite_utils
from runs import stored_rows

from regime.core.runner import run_matrix

MATRIX = """\
name: resume
seeds: [0, 1]
episodes_per_seed: 4
horizon: 80
switch_window: [30, 50]
traces: {episodes: 1}
domains:
  - name: overcooked
    protocol: v1
    options: {layout: cramped_room}
detectors:
  - name: no-detect
  - name: oracle
"""


def episode_rows(db_path):
    episodes, metrics, traces = stored_rows(db_path)
    return episodes, metrics, len(traces)


@pytest.fixture(scope="module")
def matrix_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("matrix") / "resume.yaml"
    path.write_text(textwrap.dedent(MATRIX))
    return path


@pytest.fixture(scope="module")
def reference(matrix_file, tmp_path_factory):
    db = tmp_path_factory.mktemp("ref") / "ref.db"
    summary = run_matrix(matrix_file, db, workers=1)
    assert summary.episodes_run == 16
    return episode_rows(db)


def test_rerun_skips_finished_work(matrix_file, reference, tmp_path):
    db = tmp_path / "r.db"
    run_matrix(matrix_file, db, workers=1)
    again = run_matrix(matrix_file, db, workers=1)
    assert (again.episodes_run, again.episodes_skipped) == (0, 16)
    assert episode_rows(db) == reference
    runs = list(sqlite_utils.Database(db)["runs"].rows)
    assert [r["status"] for r in runs] == ["done", "done"]
    assert runs[0]["git_commit"] and "torch" in runs[0]["versions_json"]


def test_killed_run_resumes_to_identical_rows(matrix_file, reference, tmp_path):
    db = tmp_path / "killed.db"
    proc = subprocess.Popen(
        [sys.executable, "-m", "regime.cli", "run", str(matrix_file), "--db", str(db)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    deadline = time.time() + 120
    stored = 0
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
        if db.exists():
            try:
                stored = sqlite_utils.Database(db)["episodes"].count
            except Exception:
                stored = 0
            if stored >= 3:
                break
    assert proc.poll() is None, "the run finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = sqlite_utils.Database(db)["episodes"].count
    assert 3 <= partial < 16
    resumed = run_matrix(matrix_file, db, workers=1)
    assert resumed.episodes_skipped == partial
    assert episode_rows(db) == reference


def test_two_workers_give_the_same_rows(matrix_file, reference, tmp_path):
    db = tmp_path / "w2.db"
    run_matrix(matrix_file, db, workers=2)
    assert episode_rows(db) == reference

