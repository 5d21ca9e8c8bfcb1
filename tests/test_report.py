"""`regime report` on a small real db (`regime run` of tiny paper-named matrices and `regime
bench latency`), the dynamics table on known traces, and the command's one-line errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from regime.cli import app
from regime.core.registry import load_registry
from regime.core.store import Store, to_json, trace_row
from regime.core.tables import format_value
from regime.plugins.paper.claims import FAILS, HOLDS, NOT_COMPARABLE, load_claims
from regime.plugins.paper.paper import DataError, load_paper, read

RUNNER = CliRunner()

MAIN = """\
name: paper-main
seeds: [0, 1]
episodes_per_seed: 2
horizon: 60
switch_window: [20, 30]
traces: {episodes: 1}
training: {train_episodes: 4, val_episodes: 2, epochs: 1}
domains:
  - name: maniskill
detectors:
  - name: no-detect
  - name: oracle
  - name: ua-tom
  - name: gru
"""

ABLATION = """\
name: paper-ablation
seeds: [0]
episodes_per_seed: 2
horizon: 70
switch_window: [30, 45]
training: {train_episodes: 4, val_episodes: 2, epochs: 1}
domains:
  - {name: overcooked, label: Cramped, protocol: v1, options: {layout: cramped_room}}
detectors:
  - {name: ua-tom, label: Full UA-ToM}
  - {name: ua-tom, label: "- Hier. Pred. Error", params: {prediction_error: false}}
  - {name: ua-tom, label: "- Causal Attention", params: {causal_attention: false}}
  - {name: ua-tom, label: "- Contrastive Memory", params: {contrastive_memory: false}}
  - {name: ua-tom, label: "- Integration Layer", params: {integration_layer: false}}
"""


def invoke(*args):
    return RUNNER.invoke(app, [str(a) for a in args])


def section(md: str, label: str) -> str:
    start = md.index(f" {label}: ")
    return md[start:md.index("\n### ", start)]


def grid(text: str) -> list[dict[str, str]]:
    """The first Markdown table in `text` as rows keyed by header."""
    lines = []
    for line in text[text.index("\n|"):].splitlines()[1:]:
        if not line.startswith("|"):
            break
        lines.append(line)
    split = [[c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", ln)[1:-1]]
             for ln in lines]
    return [dict(zip(split[0], row, strict=True)) for row in split[2:]]


def row_of(rows: list[dict[str, str]], name: str) -> dict[str, str]:
    (found,) = [r for r in rows if r["Paper row"] == name]
    return found


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    db = root / "results.db"
    for name, text in (("main.yaml", MAIN), ("ablation.yaml", ABLATION)):
        (root / name).write_text(text)
        result = invoke("run", root / name, "--db", db)
        assert result.exit_code == 0, result.output
    result = invoke("bench", "latency", "--steps", 10, "--db", db)
    assert result.exit_code == 0, result.output
    md, html = root / "REPRODUCTION.md", root / "REPRODUCTION.html"
    result = invoke("report", "--db", db, "--out", md, "--html", html)
    assert result.exit_code == 0, result.output
    return db, md.read_text(), html.read_text()


def our_table(db, name, tolerance=3, matrix="paper-main"):
    return load_registry().get("table", name)(Store.open(db, create=False).db,
                                              tolerance=tolerance, ci=True, matrix=matrix)


def ours_text(table, method, column):
    (row,) = [r for r in table.rows if r["Method"].rstrip("†") == method]
    col = next(c for c in table.columns if c.name == column)
    return format_value(row[column], col)


@pytest.mark.slow
def test_every_paper_table_has_its_section_with_the_papers_numbers(reported):
    _, md, html = reported
    paper = load_paper()
    for spec in paper.all_tables().values():
        assert f" {spec.label}: " in md and spec.label in html
    perseed = grid(section(md, "tab:perseed"))
    assert row_of(perseed, "UA-ToM")["Mean (paper)"] == "85.7"
    assert row_of(perseed, "BToM")["S4 (paper)"] == "24.7"
    assert row_of(grid(section(md, "tab:benefit")), "No detection")[
        "Post-Switch Collisions (paper)"] == "2.34 ± 0.40"
    assert row_of(grid(section(md, "tab:ablation")), "- Hier. Pred. Error")[
        "ManiSkill F1 (paper)"] == "0.121"
    dyn = row_of(grid(section(md, "fig:dynamics")), "UA-ToM")
    assert (dyn["Spike × (paper)"], dyn["Δ_t (paper)"]) == ("17", "0.78")


@pytest.mark.slow
def test_our_numbers_are_the_table_builders_with_cis_seeds_and_episodes(reported):
    db, md, _ = reported
    ua = row_of(grid(section(md, "tab:perseed")), "UA-ToM")
    expected = ours_text(our_table(db, "perseed"), "ua-tom", "Mean")
    assert ua["Mean (ours)"] == expected and "[" in expected
    assert (ua["Ours"], ua["Seeds"], ua["Episodes"]) == ("ua-tom", "2", "4")
    assert ua["S2 (ours)"] == "–"  # two seeds stored: S2..S4 are the paper's alone
    full = our_table(db, "full")
    gru = row_of(grid(section(md, "tab:full")), "GRU")
    assert gru["Median (paper)"] == "4"
    assert gru["Median (ours)"] == ours_text(full, "gru", "Median")
    assert gru["Latency (ours)"] == ours_text(full, "gru", "Latency")
    dyn = row_of(grid(section(md, "fig:dynamics")), "UA-ToM")
    assert dyn["Spike × (ours)"] == ours_text(our_table(db, "dynamics"), "ua-tom", "Spike ×")
    inference = grid(section(md, "tab:inference"))
    window = row_of(inference, "UA-ToM (window)")
    table = our_table(db, "inference", matrix=None)
    (mine,) = [r for r in table.rows if r["Method"] == "ua-tom" and r["Mode"] == "window"]
    assert window["Mean (ms) (paper)"] == "7.41" and window["Mean (ms) (ours)"] == \
        f"{mine['Mean (ms)']:.2f}"
    assert row_of(inference, "UA-ToM (stream)")["Mean (ms) (ours)"] != window["Mean (ms) (ours)"]


@pytest.mark.slow
def test_a_verdict_for_every_claim_with_reasons(reported):
    _, md, html = reported
    rows = grid(md[md.index("## Verdicts"):])
    claims = load_claims()
    assert [r["Claim"] for r in rows] == [c.claim for c in claims]
    by_id = {c.id: r for c, r in zip(claims, rows, strict=True)}
    assert all(r["Here"] in (HOLDS, FAILS, NOT_COMPARABLE) for r in rows)
    extended = by_id["ua-tom-crt-below-oracle"]
    assert extended["Here"] == NOT_COMPARABLE and "'paper-extended' has no stored" in \
        extended["Numbers (ours)"]
    judged = {c: by_id[c]["Here"] for c in ("latency-quantiles", "ablation-attention-overcooked",
                                            "update-spike-at-switch", "inference-within-budget")}
    assert set(judged.values()) <= {HOLDS, FAILS}, judged
    gru = row_of(grid(section(md, "tab:full")), "GRU")
    assert f"GRU Median {gru['Median (ours)']} (paper 4)" in by_id["latency-quantiles"][
        "Numbers (ours)"]
    assert by_id["ua-tom-overhead"]["Here"] == NOT_COMPARABLE  # GPU vs one CPU thread
    assert by_id["ua-tom-highest-reliability"]["On the paper's own numbers"] == FAILS
    for status, css in ((HOLDS, "holds"), (NOT_COMPARABLE, "na")):
        assert f'<td class="{css}">{status}</td>' in html


@pytest.mark.slow
def test_the_report_states_the_scale_against_the_papers_protocol(reported):
    _, md, _ = reported
    rows = grid(md[md.index("## Scale"):])
    main = {r["Quantity"]: r for r in rows if r["Matrix"] == "paper-main"}
    assert (main["Seeds"]["Paper"], main["Seeds"]["Ours"], main["Seeds"]["Ours / paper"]) == \
        ("5", "2", "40%")
    assert main["Test episodes per seed and method"]["Ours"] == "2"
    assert (main["Horizon (steps)"]["Ours"], main["Epochs"]["Ours"]) == ("60", "1")
    assert main["Training episodes per seed"]["Paper"] == "not stated"
    assert {r["Quantity"] for r in rows if r["Matrix"] == "paper-extended"} == {"not run"}


@pytest.mark.slow
def test_html_is_the_same_report_on_one_self_contained_page(reported):
    _, md, html = reported
    assert html.startswith("<!DOCTYPE html>") and "<style>" in html
    inline = re.sub(r'src="data:[^"]+"', "", html)  # figures are data URIs
    for external in ("<script", "src=", "href=", "http"):
        assert external not in inline
    md_cells = {c for ln in md.splitlines() if ln.startswith("| ") for c in
                (x.strip() for x in ln.split(" | ")) if c and "|" not in c and "`" not in c}
    text = re.sub(r"<[^>]+>", "\n", html).replace("&amp;", "&").replace("&lt;", "<") \
        .replace("&gt;", ">")
    html_cells = {c.strip() for c in text.splitlines()}
    assert md_cells - html_cells == set()


@pytest.mark.slow
def test_report_is_deterministic_and_reads_a_renamed_matrix(reported, tmp_path):
    db, md, _ = reported
    again = tmp_path / "again.md"
    assert invoke("report", "--db", db, "--out", again, "--html",
                  tmp_path / "again.html").exit_code == 0
    assert again.read_text() == md
    renamed = tmp_path / "renamed.md"
    result = invoke("report", "--db", db, "--out", renamed, "--html", tmp_path / "r.html",
                    "--matrix", "paper-extended=paper-main")
    assert result.exit_code == 0, result.output
    text = renamed.read_text()
    assert "paper-extended (stored as paper-main)" in text
    oracle = row_of(grid(section(text, "tab:adaptation")), "Oracle")
    assert oracle["CRT (ours)"] != "–" and oracle["Seeds"] == "2"


# ----------------------------------------------------------------------------- errors


def test_report_errors_are_one_line_and_write_nothing(tmp_path):
    out, html = tmp_path / "R.md", tmp_path / "R.html"
    result = invoke("report", "--db", tmp_path / "none.db", "--out", out, "--html", html)
    assert result.exit_code == 2 and "no such database" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.output
    Store.open(tmp_path / "empty.db")
    for bad in ("paper-main", "nosuch=x", "paper-main="):
        result = invoke("report", "--db", tmp_path / "empty.db", "--out", out, "--html", html,
                        "--matrix", bad)
        assert result.exit_code == 2, bad
        assert result.stderr.strip() == (
            "--matrix: expected PAPER=STORED[:CONDITION] with PAPER one of paper-main, "
            f"paper-extended, paper-overcooked, paper-ablation; got {bad!r}")
    result = invoke("report", "--db", tmp_path / "empty.db", "--out", tmp_path / "no" / "R.md",
                    "--html", html)
    assert result.exit_code == 2 and result.stderr.strip() == \
        f"--out: {tmp_path / 'no'} is not a folder"
    assert not out.exists() and not html.exists()


def test_report_on_an_empty_db_says_nothing_is_comparable(tmp_path):
    Store.open(tmp_path / "empty.db")
    out = tmp_path / "R.md"
    result = invoke("report", "--db", tmp_path / "empty.db", "--out", out, "--html",
                    tmp_path / "R.html")
    assert result.exit_code == 0, result.output
    rows = grid(out.read_text().split("## Verdicts", 1)[1])
    assert rows and {r["Here"] for r in rows} == {NOT_COMPARABLE}


def test_a_broken_data_file_names_the_file_and_field(tmp_path):
    from regime.plugins.paper.paper import Paper

    path = tmp_path / "paper.yaml"
    text = (Path(load_paper.__code__.co_filename).parent / "paper.yaml").read_text()
    path.write_text(text.replace("S0, S1, S2, S3, S4, Mean, R]", "S0, S1, Mean, R]"))
    with pytest.raises(DataError) as err:
        read(path, Paper)
    assert err.value.problems == [
        f"{path}: tables.perseed: Value error, row 'Ctx-Cond.' has 7 values for 4 columns"]
    path.write_text("tables: [")
    with pytest.raises(DataError, match=rf"{re.escape(str(path))}:1: not valid YAML"):
        read(path, Paper)


# ----------------------------------------------------------------------------- dynamics

T_S = 30
HORIZON = 80


def _dynamics_store():
    """One UA-ToM cell with known internals: ||b_t - b_{t-1}|| 1e-4 then 2e-3 at t_s + 2
    decaying by half per step, Delta_t 0.78, prediction error 1 then 2.3 at t_s + 1, and a
    belief that moves to 1.58 two steps after the switch and settles at 1."""
    store = Store.memory()
    run = store.start_run(matrix="m", command="test")
    for seed in (0, 1):
        cell = f"ua-{seed}"
        spec = {"domain": {"name": "d", "label": "d", "horizon": HORIZON},
                "detector": {"name": "ua-tom", "label": "ua-tom", "params": {}}}
        store.define_cells(run, [{"hash": cell, "matrix": "m", "domain": "d",
                                  "domain_label": "d", "detector": "ua-tom",
                                  "detector_label": "ua-tom", "seed": seed, "episodes": 1,
                                  "spec": to_json(spec), "threshold": 0.5, "warmup": 0,
                                  "params": 1, "privileged": 0, "status": "done",
                                  "run_id": run}], [1])
        rows = []
        for t in range(HORIZON):
            tau = t - T_S
            update = 1e-4 + (2e-3 * 0.5 ** (tau - 2) if tau >= 2 else 0.0)
            belief = 0.0 if tau < 1 else 1.58 if tau == 2 else 1.0
            rows.append({
                "partner_type": "a" if tau < 0 else "b", "switch_prob": 0.0, "alarm": 0,
                "type_probs": None, "action_pred": None, "partner_action": None,
                "strategy": {}, "signals": {},
                "internals": {"belief_update": update, "delta": 0.78,
                              "pred_error": 2.3 if tau == 1 else 1.0,
                              "belief": [belief, 0.0]},
                "embedding": None,
            })
        store.write_episode({
            "cell_hash": cell, "idx": 0, "run_id": run, "seed": seed, "transition": "a->b",
            "before_type": "a", "after_type": "b", "switch_time": T_S,
            "change_times": to_json([T_S]), "schedule": "[]", "horizon": HORIZON,
            "warmup": 0, "threshold": 0.5, "alarms": to_json([T_S + 2]), "wall_s": 0.0,
        }, {}, [trace_row(cell, 0, rows)])
    return store


def test_dynamics_table_on_known_traces():
    from regime.plugins.metrics.dynamics import dynamics

    table = dynamics(_dynamics_store().db, ci=True)
    (row,) = table.rows
    assert row["Δ_t"].mean == pytest.approx(0.78) and row["Δ_t range"].mean == pytest.approx(0)
    assert row["Update baseline"].mean == pytest.approx(1e-4)
    assert row["Update peak"].mean == pytest.approx(2.1e-3)
    assert row["Spike ×"].mean == pytest.approx(21.0)
    assert row["Peak τ"].mean == 2
    # back within 10% of the 2e-3 excess once 2e-3 * 0.5^k <= 2e-4: k = 4 steps
    assert row["Decay"].mean == 4
    assert row["Overshoot"].mean == pytest.approx(1.58)
    assert row["Pred. error ×"].mean == pytest.approx(2.3)
    assert row["Episodes"] == 2
    low, high = row["Spike ×"].low, row["Spike ×"].high
    assert low == pytest.approx(21.0) and high == pytest.approx(21.0)  # identical episodes
    assert np.isfinite([row[c].mean for c in row if c not in ("Domain", "Method",
                                                               "Episodes")]).all()


def test_report_at_reduced_scale_reads_the_reduced_matrices(tmp_path):
    """`--scale reduced` reads each paper matrix from its reduced copy (experiments/reduced);
    an explicit --matrix still wins."""
    Store.open(tmp_path / "empty.db")
    out = tmp_path / "R.md"
    result = invoke("report", "--db", tmp_path / "empty.db", "--out", out, "--html",
                    tmp_path / "R.html", "--scale", "reduced",
                    "--matrix", "paper-ablation=my-ablation")
    assert result.exit_code == 0, result.output
    text = out.read_text()
    for name in ("paper-main", "paper-extended", "paper-overcooked"):
        assert f"{name} (stored as {name}-r)" in text
    assert "paper-ablation (stored as my-ablation)" in text


def test_threshold_free_section_ranks_the_methods_from_the_operating_table():
    """Where a paper matrix's stored matrix has open-loop scores, the report shows its
    `operating` table and ranks the methods (not the controls) by area and by detection at
    the calibrated threshold; without open-loop scores there is no such section."""
    from test_tables import make_store

    from regime.plugins.paper import report

    store = make_store()
    blocks = report.build(store.db, load_registry(), load_paper(), load_claims(),
                          {"paper-main": report.Source("toy")})
    md = report.render(blocks)[0]
    part = md[md.index("## Beyond the paper: threshold-free detection"):]
    part = part[:part.index("\n## ", 3)]
    assert "`regime table --table operating --matrix toy --tolerance 3`" in part
    rows = {r["Method"]: r for r in grid(part)}
    assert set(rows) == {"oracle", "ua-tom", "no-detect"}
    assert rows["ua-tom"]["Area (FA ≤ 1) ↑"] == "0.844 ± 0.156"  # test_tables: (0.6875 + 1) / 2
    assert "by area: ua-tom 0.844" in part and "calibrated threshold: ua-tom 87.5" in part
    assert "oracle" not in part[part.index("by area"):]  # controls are not ranked
    bare = report.render(report.build(Store.memory().db, load_registry(), load_paper(),
                                      load_claims()))[0]
    assert "Beyond the paper" not in bare


def test_a_report_of_other_matrices_states_the_full_protocols_projected_cost(reported,
                                                                             tmp_path):
    """Read from other (e.g. reduced) matrices, the report says what the paper's full-size
    matrices would cost on one 2-worker machine: `regime bench cost --machines 1`'s figures
    from the same db. Without stored times it says nothing of cost."""
    import json

    db = reported[0]
    out = tmp_path / "R.md"
    result = invoke("report", "--db", db, "--out", out, "--html", tmp_path / "R.html",
                    "--matrix", "paper-main=paper-main")
    assert result.exit_code == 0, result.output
    text = out.read_text()
    result = invoke("bench", "cost", "--db", db, "--machines", 1, "--format", "json")
    assert result.exit_code == 0, result.output
    (every,) = [r for r in json.loads(result.output) if r["matrices"] == "all"]
    assert f"would take about **{every['wall_h_2w']:.1f} h** on one machine with 2 workers" \
        in text
    assert f"{every['fit_cpu_h']:.1f} of fits" in text
    assert f"`regime bench cost --db {db} --machines 1`" in text
    Store.open(tmp_path / "empty.db")
    result = invoke("report", "--db", tmp_path / "empty.db", "--out", out, "--html",
                    tmp_path / "R.html", "--scale", "reduced")
    assert result.exit_code == 0, result.output
    assert "full protocol" not in out.read_text()


def test_a_full_scale_report_of_a_reduced_db_points_to_scale_reduced(tmp_path):
    """The committed db holds the reduced matrices only: a bare `regime report` says which
    option reads them (it still writes the report it was asked for)."""
    store = Store.open(tmp_path / "r.db")
    store.db["runs"].insert({"matrix": "paper-main-r"})
    args = ("report", "--db", tmp_path / "r.db", "--out", tmp_path / "R.md", "--html",
            tmp_path / "R.html")
    result = invoke(*args)
    assert result.exit_code == 0, result.output
    hint = "holds no full-size paper matrix but their reduced copies: `regime report --scale " \
           "reduced` reads those"
    assert hint in result.stderr
    assert hint not in invoke(*args, "--scale", "reduced").stderr
    store.db["runs"].insert({"matrix": "paper-main"})
    assert hint not in invoke(*args).stderr
