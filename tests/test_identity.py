"""A cell's identity is everything that made it: configs, pipeline versions, each component's
code_version and distribution version. A change reruns exactly the affected cells, caches are
keyed the same way, and a rerun on a fresh db and cache writes identical rows."""

from __future__ import annotations

import json

import pytest
import sqlite_utils

from regime.core import versions
from regime.core.dataset import generate
from regime.core.factory import make_environment
from regime.core.matrix import expand, load_matrix, resolve_domain
from regime.core.registry import load_registry
from regime.core.runner import run_matrix

MATRIX = """\
name: identity
seeds: [0, 1]
episodes_per_seed: 2
horizon: 60
switch_window: [30, 40]
traces: {episodes: 1}
domains:
  - {name: overcooked, protocol: v1, options: {layout: cramped_room}}
detectors:
  - name: no-detect
  - name: oracle
"""

CONSTANT = """
import numpy as np
from regime import Detector, DetectorOutput, hookimpl


class Constant(Detector):
    name = "constant"
    calibrated = False

    def reset(self, context):
        k = len(context.domain.partner_types)
        self.uniform = np.full(k, 1.0 / k)

    def step(self, obs, partner_action, truth=None):
        return DetectorOutput(switch_prob=0.0, type_probs=self.uniform)


@hookimpl
def regime_register_detectors(register):
    register("constant", Constant)
"""


@pytest.fixture
def matrix(tmp_path):
    path = tmp_path / "identity.yaml"
    path.write_text(MATRIX)
    return path


def current_tables(db_path):
    from regime.plugins.metrics.tables import full

    return [r["Method"] for r in full(sqlite_utils.Database(db_path)).rows]


def test_code_version_bump_reruns_exactly_that_detectors_cells(matrix, tmp_path, monkeypatch):
    db = tmp_path / "r.db"
    assert run_matrix(matrix, db).episodes_run == 8
    oracle = load_registry().get("detector", "oracle")
    monkeypatch.setattr(oracle, "code_version", oracle.code_version + 1)
    again = run_matrix(matrix, db)
    assert (again.episodes_run, again.episodes_skipped) == (4, 4)  # oracle reruns, no-detect not
    cells = list(sqlite_utils.Database(db)["cells"].rows)
    assert len(cells) == 6
    versions = {json.loads(c["spec"])["code"]["detector"]["code_version"]
                for c in cells if c["detector"] == "oracle"}
    assert versions == {oracle.code_version - 1, oracle.code_version}
    # the default table shows the current oracle only: no pooled or duplicate rows
    assert current_tables(db) == ["oracle", "no-detect"]


def test_distribution_version_reruns_its_cells(matrix, tmp_path, fake_dist):
    fake_dist("regime-constant", {"regime_constant": CONSTANT},
              {"constant": "regime_constant"})
    matrix.write_text(MATRIX + "  - name: constant\n")
    db = tmp_path / "r.db"
    assert run_matrix(matrix, db).episodes_run == 12
    (spec,) = {c["spec"] for c in sqlite_utils.Database(db)["cells"].rows
               if c["detector"] == "constant" and c["seed"] == 0}
    assert json.loads(spec)["code"]["detector"] == {"code_version": 1,
                                                     "dist": "regime-constant", "version": "1.0"}
    metadata = tmp_path / "regime-constant" / "regime_constant-1.0.dist-info" / "METADATA"
    metadata.write_text(metadata.read_text().replace("Version: 1.0", "Version: 1.1"))
    again = run_matrix(matrix, db)
    assert (again.episodes_run, again.episodes_skipped) == (4, 8)


def test_every_component_and_pipeline_version_is_in_the_identity(matrix):
    registry = load_registry()
    cells = expand(load_matrix(matrix, registry), registry)
    code = cells[0].spec["code"]
    # no-detect neither fits nor calibrates
    assert code["pipeline"] == {"episode": versions.EPISODE_VERSION}
    assert set(code["domain"]["partners"]) == set(cells[0].spec["domain"]["partners"])
    assert code["domain"]["environment"]["dist"] == "regime"
    assert set(code["metrics"]) == set(registry.names("metric"))
    assert code["adapter"]["version"] == code["detector"]["version"] is not None
    # every seed of one configuration shares its tag; another configuration has another
    assert cells[0].config == cells[1].config != cells[2].config


def test_dataset_cache_is_keyed_by_the_domain_code(tmp_path, monkeypatch):
    monkeypatch.setenv("REGIME_CACHE", str(tmp_path))
    registry = load_registry()
    spec = load_matrix_text(tmp_path, registry)
    domain = resolve_domain(spec, spec.domains[0], registry)
    env = make_environment(domain, registry)
    try:
        code = expand(spec, registry)[0].spec["code"]["domain"]
        first = generate(env, domain, 0, "train", 2, code=code)
        bumped = json.loads(json.dumps(code))
        bumped["partners"]["lazy"]["code_version"] += 1
        second = generate(env, domain, 0, "train", 2, code=bumped)
        assert first.key != second.key
        assert (first.obs == second.obs).all()  # seeds come from the domain spec alone
        assert generate(env, domain, 0, "train", 2, code=code).key == first.key
    finally:
        env.close()
    assert len(list((tmp_path / "datasets").glob("*.npz"))) == 2


def load_matrix_text(tmp_path, registry):
    path = tmp_path / "m.yaml"
    path.write_text(MATRIX)
    return load_matrix(path, registry)


def test_checkpoints_are_keyed_by_the_fit_code(tmp_path):
    from kit import REGISTRY, synthetic_splits

    from regime import DomainInfo
    from regime.core.fitting import FitContext

    info = DomainInfo("shape", 6, "continuous", 2, ("a", "b"), ("s",), {"a": "s", "b": "s"}, 0.05)
    splits = synthetic_splits(info)

    def fit(code):
        cls = REGISTRY.get("detector", "gru")
        det = cls(cls.Config(epochs=1), info)
        backbone = REGISTRY.get("backbone", "state-mlp")
        context = FitContext(0, {"batch_size": 4, "window": 50},
                             backbone(backbone.Config(epochs=1), info), tmp_path, info, code=code)
        det.fit(splits, context)
        return det.checkpoint

    first = fit({"detector": {"code_version": 1}})
    assert fit({"detector": {"code_version": 1}}) == first  # the same code reuses it
    assert fit({"detector": {"code_version": 2}}) != first
    assert len(list(tmp_path.glob("gru-*.pt"))) == 2


VOLATILE = {"run_id", "wall_s", "updated_at"}

LEARNED = MATRIX.replace("  - name: oracle\n", "  - name: oracle\n  - name: gru\n") + (
    "training: {train_episodes: 3, val_episodes: 2, epochs: 1}\n")


def stored_rows(db_path):
    """Every row a run writes, without run ids, timestamps and wall times."""
    db = sqlite_utils.Database(db_path)
    out = {}
    tables = (("episodes", "cell_hash, idx"), ("episode_metrics", "cell_hash, idx, name"),
              ("traces", "cell_hash, idx"), ("cells", "hash"), ("run_cells", "cell_hash"))
    for table, order in tables:
        rows = []
        for row in db[table].rows_where(order_by=order):
            row = {k: v for k, v in row.items() if k not in VOLATILE}
            if "fit_info" in row:
                info = json.loads(row["fit_info"] or "{}")
                for timing in ("fit_s", "stages", "calibration_s"):  # how long, not what
                    info.pop(timing, None)
                row["fit_info"] = info
            rows.append(row)
        out[table] = rows
    return out


def test_a_rerun_on_a_fresh_db_and_cache_writes_identical_rows(tmp_path, monkeypatch):
    path = tmp_path / "learned.yaml"
    path.write_text(LEARNED)
    rows = []
    for attempt in ("a", "b"):
        monkeypatch.setenv("REGIME_CACHE", str(tmp_path / f"cache-{attempt}"))
        run_matrix(path, tmp_path / f"{attempt}.db")
        rows.append(stored_rows(tmp_path / f"{attempt}.db"))
    assert rows[0]["traces"] and rows[0]["episode_metrics"]
    assert any(c["threshold"] is not None and c["detector"] == "gru" for c in rows[0]["cells"])
    assert rows[0] == rows[1]


def test_git_state_hashes_code_changes_and_ignores_results_dbs(tmp_path):
    import subprocess

    from regime.core.runner import git_state

    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "results.db").write_bytes(b"rows")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    clean = git_state(tmp_path)
    assert len(clean["git_commit"]) == 40 and clean["git_dirty"] == 0
    assert clean["git_diff_hash"] == ""
    (tmp_path / "results.db").write_bytes(b"more rows")  # a run's output, not code
    assert git_state(tmp_path)["git_dirty"] == 0
    (tmp_path / "code.py").write_text("x = 2\n")
    dirty = git_state(tmp_path)
    assert dirty["git_dirty"] == 1 and len(dirty["git_diff_hash"]) == 16
    assert git_state(tmp_path) == dirty  # the same edit, the same hash
    (tmp_path / "code.py").write_text("x = 3\n")
    assert git_state(tmp_path)["git_diff_hash"] != dirty["git_diff_hash"]
    assert git_state(tmp_path / "missing")["git_commit"] == ""


FROZEN = """
from regime import Adapter, hookimpl


class Frozen(Adapter):
    name = "frozen"
    adapts = False

    def reset(self):
        self.strategy = self.domain.initial_weights()
        return self.strategy

    def step(self, belief, alarm):
        return self.strategy


@hookimpl
def regime_register_adapters(register):
    register("frozen", Frozen)
"""


def test_roles_and_open_loop_are_declared_and_stored_with_cells(tmp_path, fake_dist):
    """Tables find controls by Detector.role and call F1 open-loop by Adapter.adapts, both
    stored with each cell; no table knows a plugin by name."""
    from regime.plugins.metrics.tables import ablation

    fake_dist("regime-frozen", {"regime_frozen": FROZEN}, {"frozen": "regime_frozen"})
    text = MATRIX.replace("  - name: oracle\n", "  - name: oracle\n  - {name: oracle, label: "
                          "late, params: {delay: 3}}\n") + "adapter: {name: frozen}\n"
    path = tmp_path / "open.yaml"
    path.write_text(text)
    run_matrix(path, tmp_path / "r.db")
    db = sqlite_utils.Database(tmp_path / "r.db")
    stored = {(c["detector_label"], c["role"], c["adapts"]) for c in db["cells"].rows}
    assert stored == {("no-detect", "no-detection", 0), ("oracle", "oracle", 0),
                      ("late", "oracle", 0)}
    table = ablation(db, reference="oracle")
    assert table.title.startswith("Ablation of oracle: open-loop switch F1")
    assert [r["Configuration"] for r in table.rows] == ["oracle", "late"]


def test_cells_record_cache_hits_and_the_warmup_their_episodes_use(tmp_path, monkeypatch):
    """fit_info.cached tells a fit from a checkpoint load (cost estimates price fits only);
    a cell stores the effective warm-up, as each of its episodes does."""
    path = tmp_path / "learned.yaml"
    path.write_text(LEARNED)
    monkeypatch.setenv("REGIME_CACHE", str(tmp_path / "cache"))
    cached = {}
    for attempt in ("a", "b"):  # b: a fresh db, the same checkpoint cache
        run_matrix(path, tmp_path / f"{attempt}.db")
        db = sqlite_utils.Database(tmp_path / f"{attempt}.db")
        for cell in db["cells"].rows:
            warmups = {e["warmup"] for e in db["episodes"].rows_where("cell_hash = ?",
                                                                     [cell["hash"]])}
            assert warmups == {cell["warmup"]} and cell["warmup"] >= 1, cell["detector"]
            info = json.loads(cell["fit_info"])
            if cell["detector"] == "gru":  # the one learned detector: others fit nothing
                cached[(attempt, cell["seed"])] = info["cached"]
    assert cached == {("a", 0): False, ("a", 1): False, ("b", 0): True, ("b", 1): True}
