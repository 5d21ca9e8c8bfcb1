"""The command line: JSON listings, one-line errors with exit code 2, nothing half-written."""

import json

from typer.testing import CliRunner

from regime.cli import app
from regime.core.store import Store

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, list(args))


def test_plugins_json_lists_every_kind_with_provider_and_status():
    result = invoke("plugins", "--json")
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert all({"kind", "name", "provider", "status"} <= set(r) for r in rows)
    kinds = {r["kind"] for r in rows if r["status"] == "ok"}
    assert {"detector", "adapter"} <= kinds
    assert not [r for r in rows if r["provider"] == "regime" and r["status"] != "ok"], \
        "a built-in plugin failed to load"


def test_malformed_matrix_exits_2_and_writes_nothing(tmp_path):
    matrix = tmp_path / "bad.yaml"
    matrix.write_text("name: bad\nseeds: [0]\nepisodes_per_seed: two\ndomains: []\ndetectors: []\n")
    db = tmp_path / "out.db"
    result = invoke("run", str(matrix), "--db", str(db))
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert any(f"{matrix}:3: episodes_per_seed:" in line for line in lines)
    assert any(f"{matrix}:4: domains:" in line for line in lines)
    assert "Traceback" not in result.output
    assert not db.exists()
    assert invoke("validate", str(matrix)).exit_code == 2


def test_missing_matrix_file_is_one_line(tmp_path):
    result = invoke("validate", str(tmp_path / "nope.yaml"))
    assert result.exit_code == 2
    expected = f"{tmp_path / 'nope.yaml'}: cannot read: No such file or directory"
    assert result.stderr.strip() == expected


def test_table_errors_are_one_line(tmp_path):
    result = invoke("table", "--db", str(tmp_path / "none.db"))
    assert result.exit_code == 2
    assert "no such database" in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "none.db").exists()
    Store.open(tmp_path / "empty.db")
    result = invoke("table", "--db", str(tmp_path / "empty.db"), "--table", "nosuch")
    assert result.exit_code == 2
    assert "unknown table 'nosuch'" in result.stderr


def test_reproduce_writes_every_table_and_figure(tmp_path):
    matrix = tmp_path / "tiny.yaml"
    matrix.write_text(
        "name: tiny\nseeds: [0, 1]\nepisodes_per_seed: 2\nhorizon: 70\n"
        "switch_window: [30, 45]\ntraces: {episodes: 1}\n"
        "domains:\n  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}\n"
        "detectors:\n  - name: no-detect\n  - name: oracle\n"
    )
    out_dir = tmp_path / "paper"
    result = invoke("reproduce", str(matrix), "--db", str(tmp_path / "r.db"), "--out",
                    str(out_dir))
    assert result.exit_code == 0, result.output
    assert (out_dir / "tables" / "perseed-3.md").exists()
    assert (out_dir / "tables" / "perseed-5.tex").read_text().lstrip().startswith("\\begin")
    assert list((out_dir / "figures").glob("*.png")), result.output
