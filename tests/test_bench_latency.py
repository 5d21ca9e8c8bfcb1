"""`regime bench latency`: detector options (`--param`), the rows they are stored and shown
under, and one-line errors for bad input."""

import json

from oneline import one_line_error
from typer.testing import CliRunner

from regime.cli import app
from regime.core.registry import load_registry
from regime.core.store import Store

runner = CliRunner()


def latency(*args):
    result = runner.invoke(app, ["bench", "latency", "--domain", "overcooked", "--steps", "10",
                                 "--format", "json", *map(str, args)])
    assert result.exit_code == 0, result.output
    return result, [r for r in json.loads(result.stdout)
                    if r["detector"] not in ("framework-floor", "reference-eager")]


def test_params_reach_the_detector_and_label_its_stored_rows(tmp_path):
    db = tmp_path / "bench.db"
    _, default = latency("--detector", "gru", "--db", db)
    _, small = latency("--detector", "gru", "--param", "hidden=8", "--param", "mode=stream",
                       "--db", db)
    assert [r["mode"] for r in default] == ["stream", "window"]
    assert [(r["mode"], r["options"]) for r in small] == [("stream", {"hidden": 8})]
    assert "options" not in default[0]
    assert small[0]["params"] < default[0]["params"]  # a narrower GRU was timed
    table = load_registry().get("table", "inference")(Store.open(db, create=False).db)
    rows = {(r["Method"], r["Mode"]): r["Params"] for r in table.rows}
    # the option-timed row stands apart: it never replaces the default's figures
    assert rows[("gru", "stream")] == default[0]["params"]
    assert rows[("gru (hidden=8)", "stream")] == small[0]["params"]


def test_user_errors_are_one_line_exit_2(tmp_path):
    db = tmp_path / "never.db"
    for args, expected in [
        (["--detector", "nope"], "--detector: unknown detector 'nope'; known: "),
        (["--detector", "gru", "--param", "hidden"], "--param: expected KEY=VALUE; got 'hidden'"),
        (["--detector", "gru", "--param", "hidden=0"],
         "--param hidden: Input should be greater than or equal to 1; got 0 (gru)"),
        (["--detector", "gru", "--detector", "oracle", "--param", "hidden=8"],
         "--param hidden: Extra inputs are not permitted; got 8 (oracle)"),
        (["--param", "hidden=8"], "--param: name the detectors it applies to with --detector"),
        (["--detector", "gru", "--domain", "mars"], "--domain: unknown domain 'mars'"),
    ]:
        line = one_line_error(runner.invoke(app, ["bench", "latency", "--steps", "10", "--db",
                                                  db, *args]))
        assert line.startswith(expected), (args, line)
        assert not db.exists()  # nothing written
