"""metadata.yml (datasette) describes every table and column a fresh store has, names no
other, and its canned queries run on a fresh store."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

import regime
from regime.core.store import Store

METADATA = Path(regime.__file__).resolve().parent / "metadata.yml"


def test_every_table_and_column_of_a_fresh_store_is_described():
    described = yaml.safe_load(METADATA.read_text())["databases"]["results"]["tables"]
    db = Store.memory().db
    schema = {t: [c.name for c in db[t].columns] for t in db.table_names()}
    assert sorted(described) == sorted(schema)
    for table, columns in schema.items():
        entry = described[table]
        assert entry["description"].strip(), table
        assert sorted(entry["columns"]) == sorted(columns), table
        assert all(str(text).strip() for text in entry["columns"].values()), table
        assert set(entry.get("units", {})) <= set(columns), table


def test_canned_queries_run_on_a_fresh_store():
    queries = yaml.safe_load(METADATA.read_text())["databases"]["results"]["queries"]
    db = Store.memory().db
    assert {"benefit", "adaptation", "inference", "scale"} <= set(queries)
    for name, query in queries.items():
        assert query["title"] and query["description"], name
        params = {p: "paper-main" for p in re.findall(r":(\w+)", query["sql"])}
        assert db.execute(query["sql"], params).fetchall() == [], name
