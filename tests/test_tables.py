"""Every table from a small hand-made store, in every format, with known values."""

from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest

from regime.core import tables as T
from regime.core.registry import load_registry
from regime.core.store import Store, openloop_row, to_json, trace_row

HORIZON = 50
T_S = 20

# alarms per (detector label, seed): four episodes each, t_s = 20, horizon 50
ALARMS = {
    ("oracle", 0): [[21]] * 4,
    ("oracle", 1): [[21]] * 4,
    # +-3: 2/4, +-5: 3/4
    ("ua-tom", 0): [[22], [23], [25], []],
    # +-3: 3/4 (10 is a false alarm, 22 still detects), +-5: 4/4
    ("ua-tom", 1): [[21], [10, 22], [24], [23]],
    ("gru", 0): [[26], [26], [], []],  # +-3: 0, +-5: 0
    ("gru", 1): [[24], [27], [], [30]],  # +-3: 0, +-5: 1/4
    ("no-detect", 0): [[]] * 4,
    ("no-detect", 1): [[]] * 4,
    ("ua-tom -ssm", 0): [[24], [], [], [22]],
    ("ua-tom -ssm", 1): [[21], [], [40], []],
}
# open-loop scores (maniskill): (t, s_t) spikes of four episodes per (label, seed); zero
# elsewhere. ua-tom seed 0: 2/4 caught without a false alarm (above 0.7), 3/4 with 1/4 false
# alarm per episode (down to 0.6): area up to 1 FA/ep = 0.25 * 0.5 + 0.75 * 0.75 = 0.6875.
OPENLOOP = {
    ("oracle", 0): [{21: 1.0}] * 4,
    ("oracle", 1): [{21: 1.0}] * 4,
    ("ua-tom", 0): [{21: 0.8}, {22: 0.8}, {10: 0.7, 22: 0.6}, {}],
    ("ua-tom", 1): [{21: 0.9}] * 4,
    ("no-detect", 0): [{}] * 4,
    ("no-detect", 1): [{}] * 4,
}
DETECTOR_OF = {"ua-tom -ssm": "ua-tom"}
POST_COLLISIONS = {"oracle": 1.0, "ua-tom": 1.0, "gru": 2.0, "no-detect": 3.0,
                   "ua-tom -ssm": 2.0}
TRANSITIONS = ["helper->blocker", "blocker->helper"]
ROLES = {"oracle": "oracle", "no-detect": "no-detection"}


def make_store(extra_domain: bool = False) -> Store:
    store = Store.memory()
    db = store.db
    run = store.start_run(matrix="toy", command="test")
    domains = [("maniskill", "maniskill", "single-switch")]
    if extra_domain:
        domains += [("overcooked", "cramped", "v1"), ("overcooked", "cramped", "v2")]
    for domain, label, protocol in domains:
        for (det_label, seed), episodes in ALARMS.items():
            detector = DETECTOR_OF.get(det_label, det_label)
            cell = f"{label}-{protocol}-{det_label}-{seed}"
            spec = {"domain": {"name": domain, "label": label, "horizon": HORIZON,
                               "protocol": protocol},
                    "detector": {"name": detector, "label": det_label, "params": {}}}
            store.define_cells(run, [{
                "hash": cell, "matrix": "toy", "domain": domain, "domain_label": label,
                "detector": detector, "detector_label": det_label, "seed": seed,
                "episodes": 4, "spec": to_json(spec), "threshold": 0.5, "warmup": 0,
                "params": 1000, "privileged": int(detector == "oracle"), "status": "done",
                "run_id": run, "role": ROLES.get(detector, "method"),
            }], [4])
            for idx, alarms in enumerate(episodes):
                before, after = TRANSITIONS[idx % 2].split("->")
                episode = {
                    "cell_hash": cell, "idx": idx, "run_id": run, "seed": 100 + idx,
                    "transition": TRANSITIONS[idx % 2], "before_type": before,
                    "after_type": after, "switch_time": T_S, "change_times": to_json([T_S]),
                    "schedule": to_json([[before, 0], [after, T_S]]), "horizon": HORIZON,
                    "warmup": 0, "threshold": 0.5, "alarms": to_json(alarms), "wall_s": 0.1,
                }
                metrics = {}
                if domain == "maniskill":
                    post = POST_COLLISIONS[det_label] + (idx % 2)
                    metrics = {"post_switch_collisions": post, "total_collisions": post + 1,
                               "crt": 2 * post, "type_accuracy_post": 0.5 + 0.5 * (idx % 2),
                               "strategy_correct": float(detector == "oracle" or idx == 0)}
                else:
                    metrics = {"soups_before": 1.0, "soups_after": float(idx % 3)}
                steps = _traces(after, detector, seed, idx)
                store.write_episode(episode, metrics, [trace_row(cell, idx, steps)]
                                    if idx < 2 else [])
            if domain == "maniskill" and (det_label, seed) in OPENLOOP:
                rows = []
                for idx, spikes in enumerate(OPENLOOP[(det_label, seed)]):
                    scores = np.zeros(HORIZON)
                    scores[list(spikes)] = list(spikes.values())
                    rows.append(openloop_row(cell, idx, 500 + idx, TRANSITIONS[idx % 2], T_S,
                                             [T_S], scores))
                store.write_openloop(rows)
    store.write_benchmarks([
        {"kind": "latency", "name": "ua-tom", "host": "h", "params": 992_000, "mean_ms": 0.4,
         "p99_ms": 0.9, "mode": "stream", "figures": "{}"},
        {"kind": "latency", "name": "gru", "host": "h", "params": 119_000, "mean_ms": 0.1,
         "p99_ms": 0.3, "mode": "stream", "figures": "{}"},
    ])
    assert db["episodes"].count == len(domains) * 40
    return store


def _traces(after, detector, seed, idx):
    """Embeddings separated by type, a distance dip after t_s, UA-ToM-like internals."""
    gen = np.random.default_rng(seed * 10 + idx)
    before = "blocker" if after == "helper" else "helper"
    centre = {"helper": 0.0, "blocker": 3.0}
    rows = []
    for t in range(HORIZON):
        ptype = before if t < T_S else after
        after_switch = t > T_S
        rows.append({
            "partner_type": ptype, "switch_prob": 0.0, "alarm": 0,
            "type_probs": [1.0, 0.0] if (t <= T_S) else [0.0, 1.0],
            "action_pred": None, "partner_action": None, "strategy": {},
            "signals": {"ee_distance": 0.05 if after_switch and t % 7 == 0 else 0.3},
            "internals": {"belief_update": 1e-3 if t == T_S + 1 else 1e-4,
                          "delta": 0.78} if detector == "ua-tom" else {},
            "embedding": gen.normal(centre[ptype], 0.5, size=3)
            if detector != "no-detect" else None,
        })
    return rows


@pytest.fixture(scope="module")
def db():
    return make_store().db


@pytest.fixture(scope="module")
def registry():
    return load_registry()


def build(registry, name, db, **kw):
    return registry.get("table", name)(db, **kw)


def rows_by(table, key="Method"):
    return {r[key]: r for r in table.rows}


def test_perseed_known_rates_and_reliability(registry, db):
    t3 = rows_by(build(registry, "perseed", db, tolerance=3))
    assert t3["ua-tom"]["S0"] == pytest.approx(50.0)
    assert t3["ua-tom"]["S1"] == pytest.approx(75.0)
    assert t3["ua-tom"]["Mean"].mean == pytest.approx(62.5)
    assert t3["ua-tom"]["R"] == pytest.approx(50 / 75)
    assert t3["oracle"]["R"] == 1.0  # zero-variance seeds
    assert np.isnan(t3["gru"]["R"])  # 0 / 0
    t5 = rows_by(build(registry, "perseed", db, tolerance=5))
    assert t5["ua-tom"]["Mean"].mean == pytest.approx(87.5)
    assert t5["gru"]["S1"] == pytest.approx(25.0)


def test_perseed_rows_sorted_with_controls_in_their_blocks(registry, db):
    table = build(registry, "perseed", db)
    methods = [r["Method"] for r in table.rows]
    assert methods[0] == "oracle" and methods[-1] == "no-detect"
    middle = [r["Mean"].mean for r in table.rows[1:-1]]
    assert middle == sorted(middle, reverse=True)
    assert table.rules == (1, len(methods) - 1)


def test_tolerance_changes_rendered_output_without_rerunning(registry, db):
    a = T.render(build(registry, "perseed", db, tolerance=3), "csv")
    b = T.render(build(registry, "perseed", db, tolerance=5), "csv")
    assert a != b


def test_benefit_reduction(registry, db):
    table = build(registry, "benefit", db)
    rows = rows_by(table, "Condition")
    assert rows["No detection"]["Post-Switch Collisions"].mean == pytest.approx(3.5)
    det = next(r for k, r in rows.items() if k.startswith("Detection"))
    # mean over 4 methods of (base + 0.5): oracle 1, ua-tom 1, gru 2, ua-tom -ssm 2
    assert det["Post-Switch Collisions"].mean == pytest.approx(2.0)
    assert rows["Reduction"]["Post-Switch Collisions"] == "43%"


def test_full_latency_censoring_and_false_alarms(registry, db):
    rows = rows_by(build(registry, "full", db, tolerance=3))
    assert rows["oracle"]["Latency"].mean == pytest.approx(1.0)
    assert rows["oracle"]["Latency"].sd == 0.0
    # ua-tom seed 0: 2, 3, 5, censored 30 -> 10; seed 1: 1, 2, 4, 3 -> 2.5
    assert rows["ua-tom"]["Latency"].mean == pytest.approx((10 + 2.5) / 2)
    assert rows["ua-tom"]["Lat. (detected)"].mean == pytest.approx((10 / 3 + 2.5) / 2)
    assert rows["ua-tom"]["FA/ep"].mean == pytest.approx((0 + 0.25) / 2)
    assert rows["no-detect"]["Latency"].mean == pytest.approx(HORIZON - T_S)
    assert rows["no-detect"]["Lat. (detected)"] is None
    assert rows["gru"]["Type acc."].mean == pytest.approx(0.75)
    assert rows["oracle"]["Right strat."].mean == pytest.approx(100.0)
    assert rows["gru"]["Right strat."].mean == pytest.approx(25.0)  # 1 of 4 episodes per seed


def test_adaptation_and_ci_bounds(registry, db):
    rows = rows_by(build(registry, "adaptation", db, tolerance=3, ci=True))
    crt = rows["gru"]["CRT"]
    assert crt.mean == pytest.approx(5.0)
    assert crt.low <= crt.mean <= crt.high
    again = rows_by(build(registry, "adaptation", db, tolerance=3, ci=True))
    assert again["gru"]["CRT"] == crt  # seeded bootstrap: reproducible


def test_separability_from_traced_embeddings(registry, db):
    rows = rows_by(build(registry, "separability", db))
    assert "no-detect" not in rows  # no embeddings
    sep = rows["ua-tom"]
    assert sep["Hardest Pair"] == "blocker–helper"
    assert sep["Min Dist."] == sep["Mean Dist."] > 1.0  # two types: one pair
    assert 0.5 < sep["Silhouette"] <= 1


def test_ablation_reference_and_deltas(registry, db):
    table = build(registry, "ablation", db, tolerance=3)
    assert [r["Configuration"] for r in table.rows] == ["ua-tom", "ua-tom -ssm"]
    full, ablated = table.rows
    # ua-tom: seed 0 tp 2 fp 1 fn 2 -> 4/7; seed 1 tp 3 fp 2 fn 1 -> 6/9
    assert full["maniskill F1"].mean == pytest.approx((4 / 7 + 6 / 9) / 2)
    assert ablated["maniskill ΔF1"].endswith("%") and ablated["maniskill ΔF1"].startswith("-")


def test_inference_from_benchmarks(registry, db):
    table = build(registry, "inference", db)
    assert [r["Method"] for r in table.rows] == ["gru", "ua-tom"]
    assert table.rows[1]["Budget"] == "0.8%"


def test_overcooked_floor_and_cv_per_layout_and_variant(registry):
    db = make_store(extra_domain=True).db
    table = build(registry, "overcooked", db, tolerance=3)
    rows = rows_by(table)
    assert {"cramped v1 floor", "cramped v2 CV"} <= set(table.column_names())
    assert rows["ua-tom"]["cramped v1 floor"] == pytest.approx(62.5 - 12.5)
    assert rows["ua-tom"]["cramped v1 CV"] == pytest.approx(12.5 / 62.5)
    assert rows["oracle"]["cramped v2 CV"] == 0.0
    assert "maniskill single-switch floor" in table.column_names()  # every cell in scope
    cooking = build(registry, "cooking", db)
    assert cooking.rows[0]["Soups before"].mean == 1.0
    # cooking: the conditions that report soups; no domain is chosen by name
    assert {r["Domain"] for r in cooking.rows} == {"cramped v1", "cramped v2"}
    # with two domain labels, per-method tables carry a Domain column
    assert build(registry, "perseed", db).columns[0].name == "Domain"


def test_operating_known_areas_and_calibrated_points(registry, db):
    table = build(registry, "operating", db, tolerance=3)
    rows = rows_by(table)
    assert list(rows) == ["oracle", "ua-tom", "no-detect"]  # gru has no open-loop scores
    assert rows["oracle"]["Area"].mean == 1.0 and rows["no-detect"]["Area"].mean == 0.0
    assert rows["ua-tom"]["Area"].mean == pytest.approx((0.6875 + 1.0) / 2)
    assert rows["ua-tom"]["Area"].sd == pytest.approx((1.0 - 0.6875) / 2)
    assert rows["ua-tom"]["Det. budget"].mean == pytest.approx((50 + 100) / 2)
    # at the stored threshold 0.5: seed 0 detects 3/4 with 1/4 false alarm per episode
    assert rows["ua-tom"]["Det. cal."].mean == pytest.approx((75 + 100) / 2)
    assert rows["ua-tom"]["FA cal."].mean == pytest.approx((0.25 + 0.0) / 2)
    assert rows["ua-tom"]["Episodes"] == 8
    wider = rows_by(build(registry, "operating", db, max_false_alarms=0.25, budget=0.25))
    assert wider["ua-tom"]["Area"].mean == pytest.approx((0.5 + 1.0) / 2)
    assert wider["ua-tom"]["Det. budget"].mean == pytest.approx((75 + 100) / 2)
    with pytest.raises(T.EmptyResult, match="max_false_alarms"):
        build(registry, "operating", db, max_false_alarms=0)
@pytest.mark.parametrize("domain", ["overcooked", "cramped"])
def test_overcooked_table_selects_a_domain_by_param(registry, domain):
    """The `domain` param (plugin name or label) keeps that domain's variants only, with the
    same figures as without it; an unknown one is an empty result, not an empty table."""
    db = make_store(extra_domain=True).db
    everything = build(registry, "overcooked", db, tolerance=3)
    table = build(registry, "overcooked", db, tolerance=3, domain=domain)
    assert [c for c in table.column_names() if c != "Method"] == [
        "cramped v1 floor", "cramped v1 CV", "cramped v2 floor", "cramped v2 CV"]
    full = rows_by(everything)
    for method, row in rows_by(table).items():
        np.testing.assert_equal(row, {k: full[method][k] for k in row})  # NaN CVs equal
    with pytest.raises(T.EmptyResult, match="'nowhere'"):
        build(registry, "overcooked", db, domain="nowhere")


@pytest.mark.parametrize("name", ["perseed", "benefit", "full", "adaptation", "separability",
                                  "ablation", "operating", "inference"])
@pytest.mark.parametrize("fmt", list(T.RENDERERS))
def test_every_table_renders_in_every_format(registry, db, name, fmt):
    table = build(registry, name, db, tolerance=3, ci=(name == "adaptation"))
    text = T.render(table, fmt)
    assert text.strip()
    if fmt == "json":
        rows = json.loads(text)
        assert len(rows) == len(table.rows)
        assert all(list(r) == table.column_names() for r in rows)
    if fmt == "csv":
        parsed = list(csv.reader(io.StringIO(text)))
        assert len(parsed) == len(table.rows) + 1
        assert set(table.column_names()) <= set(parsed[0])
    if fmt == "latex":
        assert text.startswith("\\begin{table}") and text.rstrip().endswith("\\end{table}")
        for rule in ("\\toprule", "\\midrule", "\\bottomrule"):
            assert rule in text
        body = text.split("\\midrule", 1)[1]
        assert "±" not in text and "†" not in text  # unicode turned into LaTeX
        assert body.count("\\\\") >= len(table.rows)


def test_latex_escapes_and_stat_format():
    table = T.Table("A_b & 50%", [T.Column("Method", align="l"), T.Column("v", digits=1)],
                    [{"Method": "x_y†", "v": T.Stat(1.25, 0.5, 1.0, 2.0)}])
    text = T.render_latex(table)
    assert r"A\_b \& 50\%" in text
    assert r"x\_y$^\dagger$ & $1.2 \pm 0.5$ {\scriptsize [1.0, 2.0]} \\" in text


def test_json_stat_objects_and_missing_values():
    table = T.Table("t", [T.Column("a"), T.Column("b")],
                    [{"a": T.Stat(1.0, 0.1, 0.5, 1.5), "b": float("nan")}])
    assert json.loads(T.render_json(table)) == [
        {"a": {"mean": 1.0, "sd": 0.1, "ci": [0.5, 1.5]}, "b": None}
    ]
    with pytest.raises(ValueError):
        T.render(table, "html")


def test_empty_db_raises_empty_result(registry):
    db = Store.memory().db
    for name in ("perseed", "benefit", "full", "adaptation", "overcooked", "separability",
                 "ablation", "operating", "inference"):
        with pytest.raises(T.EmptyResult):
            build(registry, name, db)


def test_matrix_filter(registry, db):
    with pytest.raises(T.EmptyResult, match="other"):
        build(registry, "perseed", db, matrix="other")
    assert build(registry, "perseed", db, matrix="toy").rows


def test_ablation_reference_is_the_configuration_with_nothing_switched_off():
    from regime import results
    from regime.plugins.metrics.tables import ablation_reference

    def cell(label, params):
        return results.StoredCell(label, "m", "maniskill", "maniskill", "ua-tom", label, 0,
                                  {"detector": {"params": params}}, False, None)

    by_label = {
        "no SSM": [cell("no SSM", {"selective_ssm": False, "d_model": 32})],
        "full": [cell("full", {"selective_ssm": True, "d_model": 32})],
        "no SSM, no memory": [cell("x", {"selective_ssm": False, "contrastive_memory": False})],
    }
    assert ablation_reference("ua-tom", by_label) == "full"
    assert ablation_reference("ua-tom", {"ua-tom": [], **by_label}) == "ua-tom"


def test_docs_describe_every_table_plot_and_metric_value(registry):
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "metrics.md").read_text()
    ours = [c for c in registry.components if c.plugin == "core-metrics"]
    assert {c.kind for c in ours} == {"metric", "table", "plot"}
    for c in ours:
        if c.kind != "metric":
            assert f"`{c.name}`" in doc, f"docs/metrics.md does not describe {c.kind} {c.name}"
    stored = {r["name"] for r in make_store().db.query("select distinct name from episode_metrics")}
    for name in stored | {"pre_switch_collisions", "close_range_total", "type_accuracy"}:
        assert f"`{name}`" in doc, f"docs/metrics.md does not define {name}"


@pytest.mark.parametrize("fmt", list(T.RENDERERS))
def test_a_spread_over_one_seed_is_a_dash_in_every_renderer(fmt):
    table = T.Table("t", [T.Column("Method", align="l"), T.Column("v", digits=2)],
                    [{"Method": "m", "v": T.Stat(12.5, float("nan"))}])
    text = T.render(table, fmt)
    assert "0.00" not in text
    expected = {"rich": "12.50 ± –", "markdown": "12.50 ± –", "latex": r"$12.50 \pm$ --",
                "json": '"sd": null', "csv": "12.5,\n"}
    assert expected[fmt] in text


def test_one_seed_tables_show_no_spread_or_reliability(registry):
    store = make_store()
    store.db.execute("delete from episodes where cell_hash like '%-1'")
    rows = rows_by(build(registry, "perseed", store.db))
    assert np.isnan(rows["ua-tom"]["R"])  # R over one seed would read 1.0
    full = rows_by(build(registry, "full", store.db))
    assert np.isnan(full["ua-tom"]["Latency"].sd)
    assert "± –" in T.render(build(registry, "full", store.db), "markdown")


def test_provenance_footnotes_name_dirty_and_unrecorded_trees(registry):
    store = make_store()
    db = store.db
    notes = build(registry, "perseed", db).notes
    assert any("40 of 40 episodes come from runs that recorded no git commit" in n
               for n in notes)
    db["runs"].update(1, {"git_commit": "a" * 40, "git_dirty": 0})
    assert not [n for n in build(registry, "perseed", db).notes if "‡" in n]
    db["runs"].update(1, {"git_dirty": 1, "git_diff_hash": "feedbeef12345678"})
    (note,) = [n for n in build(registry, "perseed", db).notes if "‡" in n]
    assert "40 of 40 episodes" in note and "aaaaaaa + diff feedbeef" in note


def test_ablation_says_which_conditions_are_open_loop(registry):
    db = make_store(extra_domain=True).db
    db.execute("update cells set adapts = 0 where domain = 'maniskill'")
    table = build(registry, "ablation", db, tolerance=3)
    headers = {c.name: c.title for c in table.columns}
    assert headers["maniskill F1"] == "maniskill F1 (open-loop)"
    assert headers["cramped v1 F1"] == "cramped v1 F1 (closed-loop)"
    assert table.title.startswith("Ablation of ua-tom: switch F1")


def test_the_documented_results_table_example_runs(db):
    """docs/plugins.md's third-party table reads `regime.results` only, and agrees with the
    `full` table's false alarms (equal episodes per seed: the pooled mean is the same)."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "plugins.md").read_text()
    (code,) = re.findall(r"^`regime-fa/regime_fa/table.py`:\n\n```python\n(.*?)```", doc,
                         re.S | re.M)
    namespace: dict = {}
    exec(compile(code, "regime_fa/table.py", "exec"), namespace)
    table = namespace["false_alarms"](db, tolerance=3)
    full = build(load_registry(), "full", db, tolerance=3)
    assert {r["Method"]: r["FA/ep"] for r in table.rows} == pytest.approx(
        {m: r["FA/ep"].mean for m, r in rows_by(full).items()})
    assert table.notes and table.notes == [n for n in full.notes if n.startswith("‡")]
