"""Matrices: validation with file/line/field messages, expansion into stable cells."""

import textwrap

import pytest
from runs import SMALL_MATRIX

from regime.core.matrix import MatrixError, expand, load_matrix
from regime.core.registry import load_registry

GOOD = SMALL_MATRIX  # valid: each case edits its text


@pytest.fixture(scope="module")
def registry():
    return load_registry()


def write(tmp_path, text, name="m.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def problems(tmp_path, registry, text):
    path = write(tmp_path, text)
    with pytest.raises(MatrixError) as info:
        load_matrix(path, registry)
    return path, info.value.problems


def test_good_matrix_expands_into_stable_cells(tmp_path, registry):
    matrix = load_matrix(write(tmp_path, GOOD), registry)
    cells = expand(matrix, registry)
    assert [(c.detector, c.seed) for c in cells] == [
        ("no-detect", 0), ("no-detect", 1), ("oracle", 0), ("oracle", 1)]
    assert [c.hash for c in cells] == [c.hash for c in expand(matrix, registry)]
    assert len({c.hash for c in cells}) == 4
    # every detector faces the same episodes in a seed (paired comparison)
    assert cells[0].episode_key == cells[2].episode_key != cells[1].episode_key
    # more episodes extend cells instead of replacing them
    more = load_matrix(write(tmp_path, GOOD.replace("episodes_per_seed: 3", "episodes_per_seed: 9"),
                             "more.yaml"), registry)
    assert [c.hash for c in expand(more, registry)] == [c.hash for c in cells]
    # a detector option changes only that detector's cells
    other = load_matrix(write(tmp_path, GOOD.replace("delay: 1", "delay: 2"), "o.yaml"), registry)
    changed = [a.hash != b.hash for a, b in zip(cells, expand(other, registry), strict=True)]
    assert changed == [False, False, True, True]


def test_unknown_field_names_file_line_and_path(tmp_path, registry):
    text = GOOD.replace("horizon: 60", "horizon: 60\nhorizn: 3")
    path, lines = problems(tmp_path, registry, text)
    assert lines == [f"{path}:5: horizn: unknown field (not allowed here)"]


def test_wrong_type_and_nested_paths(tmp_path, registry):
    text = GOOD.replace("seeds: [0, 1]", "seeds: [0, x]").replace("delay: 1", "delay: -4")
    path, lines = problems(tmp_path, registry, text)
    assert any(line.startswith(f"{path}:2: seeds[1]: ") and "integer" in line for line in lines)
    # plugin options are only checked once the core fields are valid
    path, lines = problems(tmp_path, registry, GOOD.replace("delay: 1", "delay: -4"))
    assert len(lines) == 1
    assert lines[0].startswith(f"{path}:13: detectors[1].params.delay: ")
    assert "greater than or equal to 0" in lines[0]


def test_unknown_plugins_and_partners(tmp_path, registry):
    text = GOOD.replace("name: no-detect", "name: nodetect").replace(
        "protocol: v1", "protocol: v1\n    partners: [reliable, grumpy]")
    path, lines = problems(tmp_path, registry, text)
    assert any("detectors[0].name: unknown detector 'nodetect'" in line for line in lines)
    assert any("domains[0].partners[1]: unknown partner type 'grumpy'" in line for line in lines)


def test_domain_options_protocol_and_window_are_checked(tmp_path, registry):
    text = (GOOD.replace("layout: cramped_room", "layout: kitchen")
            .replace("protocol: v1", "protocol: v9")
            .replace("switch_window: [20, 40]", "switch_window: [50, 40]"))
    path, lines = problems(tmp_path, registry, text)
    joined = "\n".join(lines)
    assert "domains[0].options.layout" in joined
    assert "domains[0].protocol: expected one of ['v1', 'v2']; got 'v9'" in joined
    assert f"{path}:5: switch_window: expected 0 < start <= end < horizon" in joined


def test_yaml_syntax_and_shape_errors(tmp_path, registry):
    path, lines = problems(tmp_path, registry, "name: [unclosed\n")
    assert lines[0].startswith(f"{path}:") and "not valid YAML" in lines[0]
    path, lines = problems(tmp_path, registry, "- just\n- a list\n")
    assert lines == [f"{path}: expected a mapping of matrix fields at the top level"]
    path, lines = problems(tmp_path, registry, "name: x\n")
    assert {line.split(": ")[1] for line in lines} == {
        "seeds", "episodes_per_seed", "domains", "detectors"}


def test_yaml_tags_are_not_executed(tmp_path, registry):
    path, lines = problems(tmp_path, registry, "name: !!python/object/apply:os.system [echo]\n")
    assert lines == [f"{path}:1: unsupported YAML value of type "
                     "!!python/object/apply:os.system; expected plain text, numbers, "
                     "true/false, lists and mappings (quote a date)"]


def test_training_only_domains_make_no_cells(tmp_path, registry):
    text = GOOD.replace(
        "detectors:",
        "  - {name: overcooked, label: source, evaluate: false, protocol: v1}\ndetectors:",
    ) + "  - {name: gru, label: zero-shot, train_on: source}\n"
    cells = expand(load_matrix(write(tmp_path, text), registry), registry)
    assert {c.domain_label for c in cells} == {"overcooked"}
    (zero_shot, _) = [c for c in cells if c.detector_label == "zero-shot"]
    assert zero_shot.spec["training"]["domain"]["label"] == "source"
    path, lines = problems(tmp_path, registry, GOOD.replace("protocol: v1", "protocol: v1\n"
                                                            "    evaluate: false"))
    assert any("at least one domain must have evaluate: true" in line for line in lines)


def test_a_domain_entry_names_its_adapter_and_a_detector_entry_wins(tmp_path, registry):
    text = GOOD.replace("    options: {layout: cramped_room}\n",
                        "    options: {layout: cramped_room}\n    adapter: {name: fixed}\n")
    text = text.replace("    params: {delay: 1}\n", "    params: {delay: 1}\n"
                        "    adapter: {name: belief, params: {mode: blend}}\n")
    cells = expand(load_matrix(write(tmp_path, text), registry), registry)
    adapters = {c.detector: c.spec["adapter"]["name"] for c in cells}
    assert adapters == {"no-detect": "fixed", "oracle": "belief"}
    # the adapter is the cell's, not the episodes': the same episodes either way
    plain = expand(load_matrix(write(tmp_path, GOOD, "plain.yaml"), registry), registry)
    assert [c.episode_key for c in cells] == [c.episode_key for c in plain]
    assert cells[0].hash != plain[0].hash
    layout = "    options: {layout: cramped_room}\n"
    bad = GOOD.replace(layout, layout + "    adapter: {name: fixed, params: {x: 1}}\n")
    path, found = problems(tmp_path, registry, bad)
    assert found == [f"{path}:10: domains[0].adapter.params.x: unknown field (not allowed here)"]
