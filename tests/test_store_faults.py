"""Store faults are user errors (one line, exit 2, the file untouched), `regime table` reads
a read-only db, concurrent writers both finish with every row once, and stale runs are
marked interrupted. Read-only media and full disks are real (a tmpfs in a private mount
namespace) where the machine allows one, else those tests are skipped."""

import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import sqlite_utils
from oneline import one_line_error
from runs import stored_rows
from typer.testing import CliRunner

from regime.cli import app
from regime.core.runner import run_matrix
from regime.core.store import Store, StoreError

MATRIX = """\
name: faults
seeds: [0]
episodes_per_seed: 2
horizon: 60
switch_window: [20, 40]
traces: {episodes: 1}
domains:
  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: no-detect
  - name: oracle
"""
runner = CliRunner()


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A matrix and a small real db holding its results."""
    root = tmp_path_factory.mktemp("stored")
    matrix = root / "faults.yaml"
    matrix.write_text(MATRIX)
    run_matrix(matrix, root / "r.db", workers=1)
    return matrix, root / "r.db"


def copy_db(stored, tmp_path, name="r.db"):
    target = tmp_path / name
    shutil.copy(stored[1], target)
    return target


def one_line_exit_2(result, *fragments):
    line = one_line_error(result)
    for fragment in fragments:
        assert fragment in line, line
    return line


def test_corrupted_db_is_refused_untouched(stored, tmp_path):
    db = copy_db(stored, tmp_path)
    page = 4096
    data = bytearray(db.read_bytes())
    assert len(data) > 4 * page
    data[2 * page: 2 * page + 600] = b"\xff" * 600  # a b-tree page's header and cells
    db.write_bytes(bytes(data))
    result = runner.invoke(app, ["run", str(stored[0]), "--db", str(db)])
    one_line_exit_2(result, f"{db}: corrupted")
    assert db.read_bytes() == bytes(data)
    header = tmp_path / "header.db"
    header.write_bytes(b"\x00" * 16 + bytes(data[16:]))
    result = runner.invoke(app, ["run", str(stored[0]), "--db", str(header)])
    one_line_exit_2(result, f"{header}: not a SQLite database")
    result = runner.invoke(app, ["table", "--db", str(header)])
    one_line_exit_2(result, f"{header}: not a SQLite database")


def test_another_applications_db_gets_no_regime_tables(stored, tmp_path):
    other = tmp_path / "other.db"
    sqlite_utils.Database(other)["notes"].insert({"text": "mine"})
    before = other.read_bytes()
    result = runner.invoke(app, ["run", str(stored[0]), "--db", str(other)])
    one_line_exit_2(result, f"{other}: not a regime results database (it has other tables: "
                    "notes)")
    assert other.read_bytes() == before
    assert sqlite_utils.Database(other).table_names() == ["notes"]


def test_newer_schema_is_neither_written_nor_read(stored, tmp_path):
    db = copy_db(stored, tmp_path)
    with sqlite3.connect(db) as conn:
        conn.execute("insert into _sqlite_migrations (migration_set, name, applied_at) "
                     "values ('regime', 'm999_from_the_future', '2030-01-01')")
    conn.close()
    before = db.read_bytes()
    result = runner.invoke(app, ["run", str(stored[0]), "--db", str(db)])
    one_line_exit_2(result, "written by a newer regime (unknown migrations "
                    "m999_from_the_future); upgrade regime")
    result = runner.invoke(app, ["table", "--db", str(db)])
    one_line_exit_2(result, "written by a newer regime")
    assert db.read_bytes() == before


def test_locked_beyond_the_timeout(stored, tmp_path):
    db = copy_db(stored, tmp_path)
    Store.open(db)  # WAL mode and migrations in place, as a live writer leaves them
    before = db.read_bytes()
    holder = sqlite3.connect(db, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")  # another writer in the middle of a long transaction
    try:
        started = time.perf_counter()
        result = runner.invoke(app, ["run", str(stored[0]), "--db", str(db)],
                               env={"REGIME_DB_TIMEOUT": "1"})
        waited = time.perf_counter() - started
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    one_line_exit_2(result, f"{db}: locked by another process for more than 1 s")
    assert waited >= 1.0  # the busy timeout was honoured, not refused at once
    assert db.read_bytes() == before


def test_full_disk_mid_write_leaves_nothing_half_written(stored, tmp_path):
    db = copy_db(stored, tmp_path)
    store = Store.open(db)
    episodes = store.db["episodes"].count
    cell = next(iter(store.db["cells"].rows))["hash"]
    pages = store.db.execute("pragma page_count").fetchone()[0]
    store.db.execute(f"pragma max_page_count = {pages}")  # the disk is full from here on
    episode = {"cell_hash": cell, "idx": 99, "seed": 1, "transition": "a->b", "alarms": "[]"}
    noise = np.random.default_rng(0).normal(size=(400, 64))  # incompressible: pages of blob
    traces = [{"cell_hash": cell, "idx": 99, "steps": 1, "layout": "{}",
               "data": noise.tobytes()}]
    with pytest.raises(StoreError, match="disk full"):
        store.write_episode(episode, {"crt": 1.0}, traces)
    assert store.db["episodes"].count == episodes
    assert 99 not in store.done_episodes(cell)


def test_stale_running_runs_are_marked_interrupted(tmp_path):
    db = tmp_path / "r.db"
    store = Store.open(db)
    gone = subprocess.Popen(["true"])
    gone.wait()
    host = socket.gethostname()
    rows = {
        "dead": {"pid": gone.pid, "host": host, "started_at": "2026-01-01T00:00:00+00:00"},
        "alive": {"pid": os.getpid(), "host": host, "started_at": "2100-01-01T00:00:00+00:00"},
        # this pid is alive but was born after the run began: the run's process is gone
        "reused": {"pid": os.getpid(), "host": host, "started_at": "2001-01-01T00:00:00+00:00"},
        "elsewhere": {"pid": gone.pid, "host": host + "-other",
                      "started_at": "2026-01-01T00:00:00+00:00"},
    }
    ids = {}
    for name, fields in rows.items():
        with store.transaction():
            store.db["runs"].insert({"matrix": name, "status": "running", **fields})
            ids[name] = store.db["runs"].last_pk
    Store.open(db)
    status = {r["matrix"]: r["status"] for r in sqlite_utils.Database(db)["runs"].rows}
    assert status == {"dead": "interrupted", "alive": "running", "reused": "interrupted",
                      "elsewhere": "running"}


def test_a_run_records_its_pid_and_host(stored):
    (run,) = sqlite_utils.Database(stored[1])["runs"].rows
    assert run["pid"] > 0 and run["host"] == socket.gethostname()


WRITER = """\
name: writers
seeds: {seeds}
episodes_per_seed: 40  # seconds of writing each, so the runs overlap even on a loaded machine
horizon: 60
switch_window: [20, 40]
traces: {{episodes: 1}}
domains:
  - {{name: overcooked, protocol: v1, options: {{layout: cramped_room}}}}
detectors:
  - name: no-detect
  - name: oracle
"""


def test_two_writers_on_one_db_both_finish_with_every_row_once(tmp_path):
    """Two `regime run` processes at once, on overlapping matrices (the second holds the
    first's cells and more): both exit 0, and the db holds what one run of the larger
    matrix writes, each row once."""
    small, large = tmp_path / "small.yaml", tmp_path / "large.yaml"
    small.write_text(WRITER.format(seeds="[0]"))
    large.write_text(WRITER.format(seeds="[0, 1]"))
    db = tmp_path / "shared.db"
    procs = [subprocess.Popen([sys.executable, "-m", "regime.cli", "run", str(m), "--db",
                               str(db)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for m in (small, large)]
    outputs = [p.communicate(timeout=300) for p in procs]
    for proc, (_, stderr) in zip(procs, outputs, strict=True):
        assert proc.returncode == 0, stderr
        assert "locked" not in stderr and "Traceback" not in stderr
    reference = tmp_path / "reference.db"
    run_matrix(large, reference, workers=1)
    assert stored_rows(db) == stored_rows(reference)
    runs = list(sqlite_utils.Database(db)["runs"].rows)
    assert sorted(r["status"] for r in runs) == ["done", "done"]
    assert len({r["pid"] for r in runs}) == 2
    first, second = runs
    assert first["started_at"] <= second["ended_at"] and second["started_at"] <= \
        first["ended_at"], "the two runs did not overlap"


def in_mount_namespace(script: str) -> subprocess.CompletedProcess:
    """Run a shell script in a private mount namespace (its mounts vanish with it)."""
    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1) here: cannot make a real read-only or full filesystem")
    probe = subprocess.run(["unshare", "-m", "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip("cannot make a mount namespace (needs root or user namespaces): "
                    f"{probe.stderr.strip()}")
    return subprocess.run(["unshare", "-m", "sh", "-ec", script], capture_output=True,
                          text=True, timeout=300)


def regime(*args: str) -> str:
    return " ".join([sys.executable, "-m", "regime.cli", *args])


def test_read_only_db_runs_nothing_and_its_tables_work(stored, tmp_path):
    matrix, db = stored
    mount = tmp_path / "ro"
    mount.mkdir()
    target, out = mount / "r.db", tmp_path
    script = textwrap.dedent(f"""\
        mount -t tmpfs -o size=16m tmpfs {mount}
        cp {db} {target}
        sha256sum {target} > {tmp_path}/before
        mount -o remount,ro {mount}
        set +e
        {regime("run", str(matrix), "--db", str(target))} >{out}/run.out 2>{out}/run.err
        echo $? > {out}/run.rc
        {regime("table", "--db", str(target), "--format", "csv")} >{out}/table.out \
            2>{out}/table.err
        echo $? > {out}/table.rc
        sha256sum {target} > {tmp_path}/after
        """)
    proc = in_mount_namespace(script)
    assert proc.returncode == 0, proc.stderr
    read = lambda name: (tmp_path / name).read_text()  # noqa: E731
    assert read("run.rc").strip() == "2"
    (line,) = read("run.err").strip().splitlines()
    assert line.startswith(f"{target}: read-only") and "Traceback" not in line
    assert read("table.rc").strip() == "0", read("table.err")
    table = read("table.out")
    assert "oracle" in table and "no-detect" in table
    assert read("before") == read("after")


WITHOUT_OVERRIDE = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search,-fowner",
                    "--inh-caps", "-dac_override,-dac_read_search,-fowner"]


def test_a_db_in_a_folder_regime_may_not_write_to_is_read(stored, tmp_path):
    """A WAL-mode db in a read-only folder (as an ordinary user meets a shared results
    folder): SQLite cannot create its -shm there, yet `regime table` and `cells` show it."""
    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        pytest.skip("needs root and setpriv(1) to give up root's right to write anywhere")
    _, db = stored
    folder = tmp_path / "shared"
    folder.mkdir()
    target = folder / "r.db"
    shutil.copy(db, target)
    assert target.read_bytes()[18:20] == b"\x02\x02"  # the header's WAL mode
    target.chmod(0o444)
    folder.chmod(0o555)
    try:
        for command in (["table", "--db", str(target), "--format", "csv"],
                        ["cells", "--db", str(target)]):
            proc = subprocess.run([*WITHOUT_OVERRIDE, sys.executable, "-m", "regime.cli",
                                   *command], capture_output=True, text=True, timeout=120)
            assert proc.returncode == 0, proc.stderr
            assert "oracle" in proc.stdout
        assert sorted(p.name for p in folder.iterdir()) == ["r.db"]  # nothing written
    finally:
        folder.chmod(0o755)


def test_full_disk_is_one_line_and_the_db_untouched(stored, tmp_path):
    matrix, db = stored
    mount = tmp_path / "full"
    mount.mkdir()
    target, out = mount / "r.db", tmp_path
    script = textwrap.dedent(f"""\
        mount -t tmpfs -o size=4m tmpfs {mount}
        cp {db} {target}
        sha256sum {target} > {tmp_path}/before
        dd if=/dev/zero of={mount}/filler bs=4k 2>/dev/null || true
        set +e
        {regime("run", str(matrix), "--db", str(target))} >{out}/run.out 2>{out}/run.err
        echo $? > {out}/run.rc
        sha256sum {target} > {tmp_path}/after
        """)
    proc = in_mount_namespace(script)
    assert proc.returncode == 0, proc.stderr
    read = lambda name: (tmp_path / name).read_text()  # noqa: E731
    assert read("run.rc").strip() == "2", read("run.err")
    (line,) = read("run.err").strip().splitlines()
    assert line.startswith(f"{target}: disk full") and "Traceback" not in line
    assert read("before") == read("after")
