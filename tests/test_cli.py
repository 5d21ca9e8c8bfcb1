"""The command line: JSON listings, one-line errors with exit code 2, nothing half-written."""

import json

import sqlite_utils
from oneline import one_line_error
from typer.testing import CliRunner

from regime.cli import app
from regime.core.store import Store

runner = CliRunner()


def invoke(*args, input=None):
    return runner.invoke(app, list(args), input=input)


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
    assert "no such database" in one_line_error(invoke("table", "--db", str(tmp_path / "none.db")))
    assert not (tmp_path / "none.db").exists()
    Store.open(tmp_path / "empty.db")
    result = invoke("table", "--db", str(tmp_path / "empty.db"), "--table", "nosuch")
    assert result.exit_code == 2
    assert "unknown table 'nosuch'" in result.stderr


ALPHA = """\
name: alpha
seeds: [0, 1]
episodes_per_seed: 2
horizon: 70
switch_window: [30, 45]
traces: {episodes: 1}
domains:
  - {name: overcooked, label: kitchen, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: no-detect
  - name: oracle
tables:
  - {name: perseed, tolerances: [3, 5]}
  - full
  - inference
figures: [heatmap]
"""

BETA = """\
name: beta
seeds: [0]
episodes_per_seed: 2
horizon: 70
switch_window: [30, 45]
traces: {episodes: 1}
domains:
  - {name: overcooked, label: kitchen, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: oracle
  - {name: oracle, label: oracle late, params: {delay: 3}}
  - name: no-detect
tables:
  - {name: ablation, params: {reference: oracle}}
  - cooking
"""


def test_reproduce_builds_each_table_from_its_own_matrix(tmp_path):
    from regime.core.registry import load_registry

    paths = []
    for name, text in (("alpha", ALPHA), ("beta", BETA)):
        paths.append(tmp_path / f"{name}.yaml")
        paths[-1].write_text(text)
    db, out_dir = tmp_path / "r.db", tmp_path / "paper"
    result = invoke("reproduce", *map(str, paths), "--db", str(db), "--out", str(out_dir),
                    "--latency-steps", "20")
    assert result.exit_code == 0, result.output
    written = {p.relative_to(out_dir).as_posix() for p in out_dir.rglob("*.*")}
    assert {"alpha/tables/perseed-3.md", "alpha/tables/perseed-5.tex", "alpha/tables/full.md",
            "alpha/tables/inference.md", "beta/tables/ablation.md", "beta/tables/cooking.tex",
            "alpha/figures/heatmap.png"} <= written
    assert not any(p.startswith("beta/figures") for p in written)
    # both matrices share a domain label and the oracle's cells, yet each table holds only
    # its own matrix's configurations
    registry, store = load_registry(), Store.open(db, create=False)

    def table(name, matrix, **params):
        return registry.get("table", name)(store.db, matrix=matrix, **params)

    alpha = table("perseed", "alpha")
    assert [c.name for c in alpha.columns] == ["Method", "S0", "S1", "Mean", "R"]
    assert [r["Method"] for r in alpha.rows] == ["oracle", "no-detect"]
    ablation = table("ablation", "beta", reference="oracle")
    assert [r["Configuration"] for r in ablation.rows] == ["oracle", "oracle late"]
    assert ablation.rows[1]["kitchen ΔLat."] == "+2.0"
    assert "closed-loop" in ablation.title
    cooking = (out_dir / "beta" / "tables" / "cooking.md").read_text()
    assert "oracle late" in cooking and "± –" in cooking and "± 0.00" not in cooking
    assert "oracle late" not in (out_dir / "alpha" / "tables" / "full.md").read_text()
    inference = table("inference", "alpha")
    assert {r["Method"] for r in inference.rows} >= {"oracle", "no-detect"}
    # one db, two matrices: the unscoped table keeps them apart by matrix
    both = registry.get("table", "perseed")(store.db)
    assert {r["Domain"] for r in both.rows} == {"alpha: kitchen", "beta: kitchen"}


def test_reproduce_refuses_a_table_option_the_builder_lacks(tmp_path):
    matrix = tmp_path / "bad.yaml"
    matrix.write_text(BETA.replace("reference: oracle", "refrence: oracle"))
    result = invoke("reproduce", str(matrix), "--db", str(tmp_path / "r.db"))
    assert result.exit_code == 2
    assert "tables[0].params.refrence: table 'ablation' takes no option 'refrence'" in \
        result.stderr
    assert not (tmp_path / "r.db").exists()


def test_cells_table_all_and_prune(tmp_path):
    db = tmp_path / "r.db"
    first, second = tmp_path / "a.yaml", tmp_path / "b.yaml"
    first.write_text(ALPHA)
    second.write_text(ALPHA.replace("  - name: oracle\n",
                                    "  - name: oracle\n    params: {delay: 3}\n"))
    for matrix in (first, second):
        assert invoke("run", str(matrix), "--db", str(db)).exit_code == 0
    listed = json.loads(invoke("cells", "--db", str(db), "--json").stdout)
    stale = [r for r in listed if r["superseded"]]
    assert len(listed) == 6 and {r["detector_label"] for r in stale} == {"oracle"}
    assert all(r["matrices"] == [] for r in stale) and len(stale) == 2
    # by default only the current definition; --all shows both oracles apart, tagged
    rows = json.loads(invoke("table", "--db", str(db), "--table", "full", "--format",
                             "json").stdout)
    assert [r["Method"] for r in rows] == ["oracle", "no-detect"]
    assert rows[0]["Latency"]["mean"] == 3.0
    rows = json.loads(invoke("table", "--db", str(db), "--table", "full", "--format", "json",
                             "--all").stdout)
    tags = {r["config"] for r in listed if r["detector_label"] == "oracle"}
    assert sorted(r["Method"] for r in rows[:2]) == sorted(f"oracle #{t}" for t in tags)
    refused = invoke("prune", "--db", str(db), input="n\n")
    assert refused.exit_code == 1 and sqlite_utils.Database(db)["cells"].count == 6
    pruned = invoke("prune", "--db", str(db), "--yes")
    assert pruned.exit_code == 0, pruned.output
    assert "deleted 2 cells, 4 episodes" in pruned.stdout
    db_rows = sqlite_utils.Database(db)
    assert db_rows["cells"].count == 4 and db_rows["episodes"].count == 8
    assert db_rows["traces"].count == 4  # one traced episode per remaining cell
    assert invoke("prune", "--db", str(db), "--yes").stdout.strip() == "nothing to prune"


def test_prune_retires_a_matrix_but_not_the_cells_another_matrix_defines(tmp_path):
    db = tmp_path / "r.db"
    alpha, gamma = tmp_path / "a.yaml", tmp_path / "g.yaml"
    alpha.write_text(ALPHA)
    # gamma shares alpha's no-detect cells and has an oracle of its own
    gamma.write_text(ALPHA.replace("name: alpha", "name: gamma").replace(
        "  - name: oracle\n", "  - name: oracle\n    params: {delay: 3}\n"))
    for matrix in (alpha, gamma):
        assert invoke("run", str(matrix), "--db", str(db)).exit_code == 0
    unknown = invoke("prune", "--db", str(db), "--retire", "delta", "--yes")
    assert unknown.exit_code == 2 and "--retire: no cell of ['delta']" in unknown.stderr
    pruned = invoke("prune", "--db", str(db), "--retire", "gamma", "--yes")
    assert pruned.exit_code == 0, pruned.output
    assert "retired" in pruned.stdout and "deleted 2 cells" in pruned.stdout
    left = json.loads(invoke("cells", "--db", str(db), "--json").stdout)
    assert sorted((r["detector_label"], r["matrices"]) for r in left) == (
        [("no-detect", ["alpha", "gamma"])] * 2 + [("oracle", ["alpha"])] * 2)


def test_table_option_errors_are_one_line(tmp_path):
    db = tmp_path / "r.db"
    (tmp_path / "a.yaml").write_text(ALPHA)
    invoke("run", str(tmp_path / "a.yaml"), "--db", str(db))
    result = invoke("table", "--db", str(db), "--table", "perseed", "--param", "reference=x")
    assert result.exit_code == 2
    assert result.stderr.strip() == "--param reference: table 'perseed' takes no option " \
        "'reference'"
    result = invoke("table", "--db", str(db), "--table", "ablation", "--param", "reference=x")
    assert result.exit_code == 2 and "reference 'x' is not a configuration" in result.stderr


def test_reproduce_scale_chooses_the_paper_matrices_only(tmp_path):
    matrix = tmp_path / "m.yaml"
    matrix.write_text("name: m\n")
    result = invoke("reproduce", str(matrix), "--scale", "reduced", "--db",
                    str(tmp_path / "r.db"))
    assert result.exit_code == 2 and result.stderr.strip() == (
        "--scale: chooses the paper matrices; expected no MATRICES with it")
    assert not (tmp_path / "r.db").exists()


def test_help_lists_each_command_on_one_line_when_the_terminal_is_wide_enough():
    # a docstring's own line breaks must not break a command's help mid-sentence: at a width
    # where nothing needs wrapping, every line of a Commands panel starts with a command name
    import click
    import typer.main

    def groups(command, path):
        yield path
        for name, sub in getattr(command, "commands", {}).items():
            if isinstance(sub, click.Group):
                yield from groups(sub, [*path, name])

    for path in groups(typer.main.get_command(app), []):
        text = CliRunner().invoke(app, [*path, "--help"], terminal_width=1000,
                                  env={"COLUMNS": "1000"}).output
        panel = text.split("─ Commands ")[1].split("╰")[0].splitlines()[1:]
        assert panel, path
        broken = [line for line in panel if not line.startswith("│ ") or line[2] == " "]
        assert not broken, (path, broken)
