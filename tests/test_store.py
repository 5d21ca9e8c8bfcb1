"""The store: exact schema from a blank db, idempotent migrations and episode writes."""

import sqlite3

import pytest
import sqlite_utils

from regime.core.store import MIGRATIONS, Store, StoreError

EXPECTED = {
    "runs": ["id", "matrix", "matrix_path", "matrix_json", "command", "started_at", "ended_at",
             "status", "git_commit", "git_dirty", "host", "python", "versions_json", "pid"],
    "cells": ["hash", "matrix", "domain", "domain_label", "detector", "detector_label", "seed",
              "episodes", "spec", "threshold", "warmup", "params", "privileged", "fit_info",
              "status", "run_id", "updated_at"],
    "episodes": ["cell_hash", "idx", "run_id", "seed", "transition", "before_type", "after_type",
                 "switch_time", "change_times", "schedule", "horizon", "warmup", "threshold",
                 "alarms", "wall_s"],
    "episode_metrics": ["cell_hash", "idx", "name", "value"],
    "traces": ["cell_hash", "idx", "t", "partner_type", "switch_prob", "alarm", "type_probs",
               "action_pred", "partner_action", "strategy", "signals", "internals", "embedding"],
    "benchmarks": ["id", "kind", "name", "created_at", "host", "params", "mean_ms", "p99_ms",
                   "mode", "figures"],
    "failures": ["id", "run_id", "cell_hash", "stage", "episode", "step", "cause", "traceback",
                 "created_at"],
}


def test_blank_db_migrates_to_the_exact_schema(tmp_path):
    store = Store.open(tmp_path / "r.db")
    tables = set(store.db.table_names()) - {"_sqlite_migrations"}
    assert tables == set(EXPECTED)
    for name, columns in EXPECTED.items():
        assert [c.name for c in store.db[name].columns] == columns
    assert store.db["episodes"].pks == ["cell_hash", "idx"]
    assert store.db["traces"].pks == ["cell_hash", "idx", "t"]
    # plain SQLite types only: datasette needs no adapter
    types = {c.type for t in EXPECTED for c in store.db[t].columns}
    assert types <= {"TEXT", "INTEGER", "FLOAT", "REAL"}


def test_migrations_are_idempotent(tmp_path):
    path = tmp_path / "r.db"
    Store.open(path)
    Store.open(path)
    db = sqlite_utils.Database(path)
    assert [m.name for m in MIGRATIONS.applied(db)] == ["m001_initial",
                                                        "m003_failures_and_run_pids"]
    assert MIGRATIONS.pending(db) == []


def episode_row(idx=0):
    return {"cell_hash": "abc", "idx": idx, "seed": 1, "transition": "a->b", "before_type": "a",
            "after_type": "b", "switch_time": 40, "change_times": "[40]",
            "schedule": '[["a",0],["b",40]]', "horizon": 100, "warmup": 0, "threshold": 0.5,
            "alarms": "[41]", "wall_s": 0.1}


def test_episode_write_is_one_idempotent_transaction(tmp_path):
    store = Store.open(tmp_path / "r.db")
    store.upsert_cell({"hash": "abc", "matrix": "m", "status": "pending"})
    trace = [{"cell_hash": "abc", "idx": 0, "t": t, "switch_prob": 0.1} for t in range(3)]
    assert store.write_episode(episode_row(), {"post_collisions": 2.0}, trace)
    assert not store.write_episode(episode_row(), {"post_collisions": 9.0}, trace)
    assert store.db["episode_metrics"].count == 1
    assert store.db["traces"].count == 3
    assert store.done_episodes("abc") == {0}
    # a failing write leaves nothing half-written
    bad_trace = [{"cell_hash": "abc", "idx": 1, "t": 0}, {"cell_hash": "abc", "idx": 1, "t": 0}]
    with pytest.raises(sqlite3.IntegrityError):
        store.write_episode(episode_row(1), {"x": 1.0}, bad_trace)
    assert store.done_episodes("abc") == {0}
    assert store.db["episode_metrics"].count == 1


def test_missing_or_foreign_db_is_a_clear_error(tmp_path):
    with pytest.raises(StoreError, match="no such database"):
        Store.open(tmp_path / "absent.db", create=False)
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite at all" * 100)
    with pytest.raises(StoreError, match="not a SQLite database"):
        Store.open(junk, create=False)
    other = tmp_path / "other.db"
    sqlite_utils.Database(other)["x"].insert({"a": 1})
    with pytest.raises(StoreError, match="not a regime results database"):
        Store.open(other, create=False)
