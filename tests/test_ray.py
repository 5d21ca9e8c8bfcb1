"""`regime run --executor ray` on a real Ray cluster gives the episode rows `--executor
local` gives. Ray binds to the machine's interface address, so the cluster runs in network
and PID namespaces of its own (loopback only; its processes end with the namespace)."""

from __future__ import annotations

import importlib.util
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import pytest
import sqlite_utils
from runs import stored_rows

from regime.core.runner import run_matrix

MATRIX = """\
name: ray
seeds: [0, 1]
episodes_per_seed: 3
horizon: 60
switch_window: [20, 40]
training: {train_episodes: 3, val_episodes: 2, epochs: 1}
traces: {episodes: 1}
domains:
  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: no-detect
  - name: oracle
  - name: gru
    params: {hidden: 16}
"""


def rows(db: Path):
    cells = sqlite_utils.Database(db)["cells"].rows_where(order_by="hash")
    return (*stored_rows(db), [(r["hash"], r["threshold"], r["status"]) for r in cells])


def isolated() -> list[str]:
    """The unshare prefix for a loopback-only network and a private PID space, or skip."""
    if importlib.util.find_spec("ray") is None:
        pytest.skip("Ray is not installed (pip install 'regime[ray]')")
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1): Ray traffic cannot be kept on loopback here")
    prefix = ["unshare", "--net", "--pid", "--fork", "--mount-proc", "--kill-child"]
    probe = subprocess.run([*prefix, "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip("cannot make network and PID namespaces (needs root or user "
                    f"namespaces): {probe.stderr.strip()}")
    return prefix


def test_ray_executor_stores_the_rows_the_local_one_does(tmp_path):
    prefix = isolated()
    matrix = tmp_path / "ray.yaml"
    matrix.write_text(MATRIX)
    local = tmp_path / "local.db"
    run_matrix(matrix, local, workers=1)
    ray_db = tmp_path / "ray.db"
    bin_dir = Path(sys.executable).parent
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # Ray's socket paths must stay short
    script = textwrap.dedent(f"""\
        set -e
        ip link set lo up
        {bin_dir / "ray"} start --head --port=6379 --num-cpus=2 --temp-dir={temp} \\
            --disable-usage-stats --include-dashboard=false > {tmp_path}/ray-start.log 2>&1
        {sys.executable} -m regime.cli run {matrix} --db {ray_db} --executor ray \\
            --address 127.0.0.1:6379
        """)
    # a fresh cache: Ray's workers generate the datasets and fit the detectors themselves
    # Ray >= 2.61 authenticates by token: one of the test's own, shared by head and driver
    env = {**os.environ, "REGIME_CACHE": str(tmp_path / "ray-cache"),
           "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    try:
        proc = subprocess.run([*prefix, "sh", "-c", script], capture_output=True, text=True,
                              env=env, timeout=600)
    finally:
        shutil.rmtree(temp, ignore_errors=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr + (
        (tmp_path / "ray-start.log").read_text() if (tmp_path / "ray-start.log").exists() else "")
    assert "Traceback" not in proc.stderr
    assert "18 episodes run" in proc.stdout
    assert list((tmp_path / "ray-cache" / "checkpoints").glob("gru-*.pt"))  # fitted there
    assert rows(ray_db) == rows(local)
    (run,) = sqlite_utils.Database(ray_db)["runs"].rows
    assert run["status"] == "done" and "--executor ray" in run["command"]


def test_no_cluster_at_the_address_is_one_line(tmp_path):
    prefix = isolated()
    matrix = tmp_path / "ray.yaml"
    matrix.write_text(MATRIX)
    db = tmp_path / "none.db"
    proc = subprocess.run(
        [*prefix, sys.executable, "-m", "regime.cli", "run", str(matrix), "--db", str(db),
         "--executor", "ray", "--address", "127.0.0.1:6399"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith("--address")]
    assert lines and "cannot start or reach a Ray cluster" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not db.exists()


NOT_RAY = """
import socket, sys
server = socket.create_server(("127.0.0.1", 0))
print(server.getsockname()[1], flush=True)
held = []
while True:
    held.append(server.accept()[0])  # accepts and never answers, as a stray service might
"""


def test_something_that_is_not_ray_at_the_address_is_one_line_in_bounded_time(tmp_path):
    """Ray would retry for many minutes, printing reconnect lines; regime waits
    $REGIME_RAY_TIMEOUT seconds, says so in one line, keeps Ray's lines in a log file."""
    prefix = isolated()
    matrix = tmp_path / "ray.yaml"
    matrix.write_text(MATRIX)
    db = tmp_path / "none.db"
    script = (f"{sys.executable} -c '{NOT_RAY}' > {tmp_path}/port & sleep 1; "
              f"{sys.executable} -m regime.cli run {matrix} --db {db} --executor ray "
              f"--address 127.0.0.1:$(cat {tmp_path}/port)")
    env = {**os.environ, "REGIME_RAY_TIMEOUT": "5", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    proc = subprocess.run([*prefix, "sh", "-c", f"ip link set lo up; {script}"],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines  # none of Ray's own lines
    assert "cannot start or reach a Ray cluster: no answer within 5 s" in lines[0]
    log = Path(lines[0].rsplit("Ray's log: ", 1)[1].rstrip(")"))
    assert log.exists()
    assert not db.exists()
