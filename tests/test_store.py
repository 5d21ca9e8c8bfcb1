"""The store: exact schema from a blank db, idempotent migrations (the oldest schema
upgrades), episode writes, binary traces and cell deletion."""

import json
import sqlite3

import numpy as np
import pytest
import sqlite_utils

from regime.core import traces as codec
from regime.core.matrix import config_tag
from regime.core.results import memberships, read_openloop, read_traces
from regime.core.store import (
    MIGRATIONS,
    Store,
    StoreError,
    cell_listing,
    openloop_row,
    trace_row,
)

EXPECTED = {
    "runs": ["id", "matrix", "matrix_path", "matrix_json", "command", "started_at", "ended_at",
             "status", "git_commit", "git_dirty", "host", "python", "versions_json",
             "git_diff_hash", "pid", "overrides_json"],
    "cells": ["hash", "matrix", "domain", "domain_label", "detector", "detector_label", "seed",
              "episodes", "spec", "threshold", "warmup", "params", "privileged", "fit_info",
              "status", "run_id", "updated_at", "config", "role", "adapts"],
    "run_cells": ["run_id", "cell_hash", "episodes"],
    "episodes": ["cell_hash", "idx", "run_id", "seed", "transition", "before_type", "after_type",
                 "switch_time", "change_times", "schedule", "horizon", "warmup", "threshold",
                 "alarms", "wall_s"],
    "episode_metrics": ["cell_hash", "idx", "name", "value"],
    "traces": ["cell_hash", "idx", "steps", "layout", "data"],
    "benchmarks": ["id", "kind", "name", "created_at", "host", "params", "mean_ms", "p99_ms",
                   "mode", "figures", "matrix", "git_commit", "git_dirty", "git_diff_hash"],
    "failures": ["id", "run_id", "cell_hash", "stage", "episode", "step", "cause", "traceback",
                 "created_at"],
    "openloop": ["cell_hash", "idx", "seed", "transition", "switch_time", "change_times",
                 "horizon", "scores"],
}
LATEST = ("m002_identity_provenance_traces", "m003_failures_and_run_pids",
          "m004_openloop_scores", "m005_run_overrides")


def test_blank_db_migrates_to_the_exact_schema(tmp_path):
    store = Store.open(tmp_path / "r.db")
    tables = set(store.db.table_names()) - {"_sqlite_migrations"}
    assert tables == set(EXPECTED)
    for name, columns in EXPECTED.items():
        assert [c.name for c in store.db[name].columns] == columns
    assert store.db["episodes"].pks == ["cell_hash", "idx"]
    assert store.db["traces"].pks == ["cell_hash", "idx"]
    assert store.db["run_cells"].pks == ["run_id", "cell_hash"]
    # plain SQLite types only: datasette needs no adapter
    types = {c.type for t in EXPECTED for c in store.db[t].columns}
    assert types <= {"TEXT", "INTEGER", "FLOAT", "REAL", "BLOB"}


def test_migrations_are_idempotent(tmp_path):
    path = tmp_path / "r.db"
    Store.open(path)
    Store.open(path)
    db = sqlite_utils.Database(path)
    assert [m.name for m in MIGRATIONS.applied(db)] == ["m001_initial", *LATEST]
    assert MIGRATIONS.pending(db) == []


def episode_row(idx=0):
    return {"cell_hash": "abc", "idx": idx, "seed": 1, "transition": "a->b", "before_type": "a",
            "after_type": "b", "switch_time": 40, "change_times": "[40]",
            "schedule": '[["a",0],["b",40]]', "horizon": 100, "warmup": 0, "threshold": 0.5,
            "alarms": "[41]", "wall_s": 0.1}


def steps(n=6, embedding=True):
    gen = np.random.default_rng(0)
    return [{"partner_type": "a" if t < 3 else "b", "switch_prob": gen.random(), "alarm": t == 4,
             "type_probs": gen.random(2), "action_pred": None,
             "partner_action": None if t == 0 else gen.normal(size=4),
             "strategy": {"x": 1.0}, "signals": {"d": gen.random()},
             "internals": {"delta": gen.random()} if t else {},
             "embedding": gen.normal(size=5) if embedding else None} for t in range(n)]


def test_episode_write_is_one_idempotent_transaction(tmp_path):
    store = Store.open(tmp_path / "r.db")
    store.upsert_cell({"hash": "abc", "matrix": "m", "status": "pending"})
    trace = [trace_row("abc", 0, steps())]
    assert store.write_episode(episode_row(), {"post_collisions": 2.0}, trace)
    assert not store.write_episode(episode_row(), {"post_collisions": 9.0}, trace)
    assert store.db["episode_metrics"].count == 1
    assert store.db["traces"].count == 1
    assert store.done_episodes("abc") == {0}
    # a failing write leaves nothing half-written
    bad_trace = [trace_row("abc", 1, steps()), trace_row("abc", 1, steps())]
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


def test_traces_round_trip_at_their_stored_precision():
    original = steps(50)
    original[7]["internals"]["label"] = "not a number"  # kept exactly, as JSON
    original[9]["embedding"] = np.full(5, 1e6)  # beyond float16: this episode stays float32
    layout, data = codec.encode(original)
    trace = codec.decode("abc", 0, layout, data)
    assert trace.partner_type == [s["partner_type"] for s in original]
    np.testing.assert_array_equal(trace.arrays["switch_prob"],
                                  np.float32([s["switch_prob"] for s in original]))
    np.testing.assert_array_equal(trace.arrays["alarm"], [int(s["alarm"]) for s in original])
    assert np.isnan(trace.arrays["partner_action"][0]).all()  # None at t = 0
    np.testing.assert_array_equal(trace.arrays["partner_action"][1:],
                                  np.float32([s["partner_action"] for s in original[1:]]))
    assert "action_pred" not in trace.arrays  # None at every step: not stored
    assert np.isnan(trace.group("internals")["delta"][0])  # a key step 0 did not report
    assert trace.extra["internals/label"][7] == "not a number"
    assert trace.group("signals")["d"].dtype == np.float32
    emb = trace.arrays["embedding"]
    assert emb.dtype == np.float32 and emb[9, 0] == 1e6
    assert ["embedding", "<f4", [50, 5]] in json.loads(layout)["fields"]
    layout16, data16 = codec.encode(steps(50))
    assert ["embedding", "<f2", [50, 5]] in json.loads(layout16)["fields"]
    emb16 = codec.decode("abc", 0, layout16, data16).arrays["embedding"]
    expected = np.array([s["embedding"] for s in steps(50)])
    # float16 deviations from the per-dimension mean: error within 2^-11 of the deviation
    bound = np.abs(expected - expected.mean(axis=0)) * 2 ** -11 + 1e-7
    assert np.all(np.abs(emb16 - expected) <= bound)
    without = codec.decode("abc", 0, *codec.encode(steps(50), keep_embedding=False))
    assert "embedding" not in without.arrays


def _old_schema_db(path):
    """A db as regime wrote it before m002: per-step JSON traces, controls by name."""
    db = sqlite_utils.Database(path)
    MIGRATIONS.apply(db, stop_before=LATEST[0])
    db["runs"].insert({"id": 1, "matrix": "old", "status": "done", "git_commit": "abc",
                       "git_dirty": 1})
    spec = {"domain": {"name": "d", "label": "d", "horizon": 6}, "detector": {"name": "oracle"},
            "seed": 0}
    for name in ("oracle", "gru"):
        db["cells"].insert({"hash": name, "matrix": "old", "domain": "d", "domain_label": "d",
                            "detector": name, "detector_label": name, "seed": 0, "episodes": 1,
                            "spec": json.dumps(spec), "threshold": 0.5, "privileged": 0,
                            "status": "done", "run_id": 1})
        db["episodes"].insert({**episode_row(), "cell_hash": name, "run_id": 1, "horizon": 6,
                               "switch_time": 3, "change_times": "[3]", "alarms": "[4]"})
        for t, step in enumerate(steps()):
            db["traces"].insert({
                "cell_hash": name, "idx": 0, "t": t, "partner_type": step["partner_type"],
                "switch_prob": round(step["switch_prob"], 6), "alarm": int(step["alarm"]),
                "type_probs": json.dumps(step["type_probs"].round(6).tolist()),
                "action_pred": "null",
                "partner_action": json.dumps(None if step["partner_action"] is None
                                             else step["partner_action"].round(6).tolist()),
                "strategy": json.dumps(step["strategy"]), "signals": json.dumps(step["signals"]),
                "internals": json.dumps(step["internals"]),
                "embedding": json.dumps(step["embedding"].round(4).tolist()),
            })
    return spec


def test_oldest_schema_upgrades_in_place_when_opened(tmp_path):
    path = tmp_path / "old.db"
    spec = _old_schema_db(path)
    store = Store.open(path, create=False)  # a read path upgrades too
    assert MIGRATIONS.pending(store.db) == []
    cells = {r["hash"]: r for r in store.db["cells"].rows}
    assert cells["oracle"]["role"] == "oracle" and cells["gru"]["role"] == "method"
    assert cells["gru"]["config"] == config_tag(spec)
    assert {(m.matrix, m.cell_hash, m.current) for m in memberships(store.db)} == {
        ("old", "oracle", True), ("old", "gru", True)}
    (trace, _) = list(read_traces(store.db))
    original = steps()
    np.testing.assert_allclose(trace.arrays["switch_prob"],
                               [round(s["switch_prob"], 6) for s in original], rtol=1e-6)
    np.testing.assert_allclose(trace.arrays["embedding"],
                               [s["embedding"] for s in original], rtol=2e-3, atol=1e-4)
    assert trace.partner_type == [s["partner_type"] for s in original]
    from regime.core.registry import load_registry

    table = load_registry().get("table", "perseed")(store.db)
    assert [r["Method"] for r in table.rows] == ["oracle", "gru"]
    assert any("Dirty tree" in n for n in table.notes)


def test_a_corrupt_old_db_is_one_clear_error(tmp_path):
    path = tmp_path / "old.db"
    _old_schema_db(path)
    db = sqlite_utils.Database(path)
    db.execute("drop table runs")  # m002 adds a column to it
    with pytest.raises(StoreError, match="cannot upgrade"):
        Store.open(path, create=False)
    assert MIGRATIONS.pending(sqlite_utils.Database(path))  # rolled back, nothing half-done


def superseded(db) -> set[str]:
    return {c["hash"] for c in cell_listing(db) if c["superseded"]}


def test_superseded_cells_and_transactional_deletion(tmp_path):
    store = Store.open(tmp_path / "r.db")
    runs = [store.start_run(matrix=m) for m in ("a", "a", "b")]
    def define(run, cells, n):
        store.define_cells(run, [{"hash": c, "matrix": "a", "status": "done"} for c in cells],
                           [n] * len(cells))

    define(runs[0], ["old", "kept"], 4)
    define(runs[1], ["kept", "new"], 8)
    define(runs[2], ["other"], 2)
    store.start_run(matrix="a")  # a run that failed before defining its cells changes nothing
    for cell in ("old", "kept", "new", "other"):
        store.write_episode({**episode_row(), "cell_hash": cell}, {"m": 1.0},
                            [trace_row(cell, 0, steps())])
        store.write_openloop([openloop_row(cell, i, 7, "a->b", 40, [40], np.full(5, 0.25))
                              for i in range(2)])
    store.write_openloop([openloop_row("old", 0, 7, "a->b", 40, [40], np.zeros(5))])  # kept
    (scores,) = read_openloop(store.db, ["old"]).values()
    np.testing.assert_array_equal(scores.scores, np.full((2, 5), 0.25))
    assert (scores.idx, scores.switch_times, scores.change_times) == ([0, 1], [40] * 2,
                                                                      [[40]] * 2)
    assert superseded(store.db) == {"old"}
    current = {(m.matrix, m.cell_hash): m.episodes for m in memberships(store.db)}
    assert current == {("a", "kept"): 8, ("a", "new"): 8, ("b", "other"): 2}
    every = {(m.matrix, m.cell_hash): m.current for m in memberships(store.db, superseded=True)}
    assert every == {("a", "old"): False, ("a", "kept"): True, ("a", "new"): True,
                     ("b", "other"): True}
    counts = store.delete_cells(["old"])
    assert counts == {"traces": 1, "episode_metrics": 1, "episodes": 1, "openloop": 2,
                      "run_cells": 1, "failures": 0, "cells": 1}
    assert superseded(store.db) == set()
    assert store.db["episodes"].count == 3


def test_float16_embeddings_keep_separability_statistics():
    """Embeddings are stored as float16 deviations: the separability table must not move. A
    hard case: 64 dimensions whose spreads span three orders of magnitude, with type offsets
    up to 150 times the smallest spread, on a large constant offset (which plain float16
    would round the spread of away)."""
    from regime.core.stats import separability

    gen = np.random.default_rng(1)
    scales = np.logspace(-3, 0, 64)
    types = ["a", "b", "c", "d"]
    x = 10 + np.concatenate([gen.normal(0.05 * i, scales, size=(300, 64)) for i in range(4)])
    labels = [t for t in types for _ in range(300)]
    stored = [{"partner_type": y, "switch_prob": 0.0, "alarm": 0, "embedding": e}
              for y, e in zip(labels, x, strict=True)]
    layout, data = codec.encode(stored)
    assert ["embedding", "<f2", [1200, 64]] in json.loads(layout)["fields"]
    decoded = codec.decode("c", 0, layout, data).arrays["embedding"]
    exact, half = separability(x, labels), separability(decoded.astype(float), labels)
    # within 0.1%: far below the estimate's own sampling error at 300 points per type in 64-D
    assert half.min_distance == pytest.approx(exact.min_distance, rel=1e-3)
    assert half.mean_distance == pytest.approx(exact.mean_distance, rel=1e-3)
    assert half.silhouette == pytest.approx(exact.silhouette, abs=1e-4)
    assert half.hardest_pair == exact.hardest_pair
