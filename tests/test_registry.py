"""Plugin discovery: built-ins through entry points, broken and duplicate plugins reported."""

import importlib.metadata as md
import re

import pytest

from regime.core.registry import PluginError, get_plugin_manager, load_registry


def builtin_entry_points():
    return [ep for ep in md.entry_points(group="regime") if ep.dist.name == "regime"]


def test_builtins_come_through_entry_points():
    registry = load_registry()
    rows = {(r["kind"], r["name"]): r for r in registry.rows()}
    for key in [("detector", "oracle"), ("detector", "no-detect"), ("adapter", "belief")]:
        assert rows[key]["provider"] == "regime"
        assert rows[key]["status"] == "ok"
    declared = {ep.name for ep in builtin_entry_points()}
    assert {"control-detectors", "adapters"} <= declared


def test_broken_plugin_is_reported_and_others_keep_working(fake_dist):
    eps = fake_dist(
        "broken-plugin",
        {"broken_plugin_mod": "raise ImportError('needs a missing library')\n"},
        {"broken": "broken_plugin_mod"},
    )
    registry = load_registry(entry_points=builtin_entry_points() + eps)
    (failure,) = [f for f in registry.failures if f.plugin == "broken"]
    assert failure.provider == "broken-plugin"
    assert "needs a missing library" in failure.cause
    assert registry.get("detector", "oracle").name == "oracle"
    listed = [r for r in registry.rows() if r["name"] == "broken"]
    assert listed[0]["status"].startswith("error: failed to import: ImportError")
    assert listed[0]["version"] == "1.0"


def test_failing_hook_is_reported(fake_dist):
    eps = fake_dist(
        "bad-hook",
        {
            "bad_hook_mod": """
            from regime import hookimpl

            @hookimpl
            def regime_register_detectors(register):
                raise RuntimeError("boom in hook")
            """
        },
        {"bad-hook": "bad_hook_mod"},
    )
    registry = load_registry(entry_points=builtin_entry_points() + eps)
    assert any("boom in hook" in f.cause and f.provider == "bad-hook" for f in registry.failures)
    assert "oracle" in registry.names("detector")


def test_duplicate_names_are_an_error_naming_both_providers(fake_dist):
    eps = fake_dist(
        "dup-plugin",
        {
            "dup_plugin_mod": """
            from regime import hookimpl

            @hookimpl
            def regime_register_detectors(register):
                register("oracle", "dup_plugin_mod:Whatever")
            """
        },
        {"dup": "dup_plugin_mod"},
    )
    registry = load_registry(entry_points=builtin_entry_points() + eps)
    with pytest.raises(PluginError) as info:
        registry.get("detector", "oracle")
    assert "regime" in str(info.value) and "dup-plugin" in str(info.value)
    assert any("duplicate" in line for line in registry.problems())


def test_misspelt_hook_is_caught(fake_dist):
    eps = fake_dist(
        "typo-plugin",
        {
            "typo_plugin_mod": """
            from regime import hookimpl

            @hookimpl
            def regime_register_detector(register):
                pass
            """
        },
        {"typo": "typo_plugin_mod"},
    )
    registry = load_registry(entry_points=eps)
    assert registry.failures, "a hook that matches no spec must be reported"


def test_unknown_name_lists_known_ones():
    registry = load_registry()
    with pytest.raises(PluginError, match="unknown detector 'nope'; known: .*oracle"):
        registry.get("detector", "nope")


def test_lazy_target_failure_is_reported_at_use(fake_dist):
    eps = fake_dist(
        "lazy-plugin",
        {
            "lazy_plugin_mod": """
            from regime import hookimpl

            @hookimpl
            def regime_register_detectors(register):
                register("ghost", "lazy_plugin_missing_module:Ghost")
            """
        },
        {"lazy": "lazy_plugin_mod"},
    )
    registry = load_registry(entry_points=eps)
    assert registry.component("detector", "ghost").status == "ok"  # not imported yet
    with pytest.raises(PluginError, match="lazy-plugin 1.0 failed to load"):
        registry.get("detector", "ghost")


def test_controls_are_found_by_role_and_broken_detectors_skipped(fake_dist):
    eps = fake_dist(
        "role-plugin",
        {
            "role_plugin_mod": """
            from regime import Detector, hookimpl

            class Silent(Detector):
                name = "silent"
                role = "no-detection"

            @hookimpl
            def regime_register_detectors(register):
                register(Silent)
                register("ghost", "role_plugin_missing_module:Ghost")
            """
        },
        {"roles": "role_plugin_mod"},
    )
    registry = load_registry(entry_points=eps)  # the ghost fails to import: skipped
    assert registry.with_role("no-detection") == ["silent"]
    assert registry.with_role("oracle") == []


def test_each_call_builds_a_fresh_manager():
    assert get_plugin_manager() is not get_plugin_manager()


TOY = """
from regime import Adapter, Detector, DetectorOutput, PartnerPolicy, hookimpl


class Page(Detector):
    name = "page"

    def reset(self, context):
        pass

    def step(self, obs, partner_action, truth=None):
        return DetectorOutput(0.0, [1.0])


class Nameless(Detector):
    def reset(self, context):
        pass

    def step(self, obs, partner_action, truth=None):
        return DetectorOutput(0.0, [1.0])


class Helper(PartnerPolicy):
    name = "toy-helper"
    domain = "toy"

    def act(self, view):
        return 0


class Keep(Adapter):
    name = "keep"

    def step(self, belief, alarm):
        return {}
"""


def toy_registry(fake_dist, hook_body: str, requires=()):
    source = TOY + "\n\n@hookimpl\ndef regime_register_detectors(register):\n" + hook_body
    eps = fake_dist("toy-plugin", {"toy_mod": source}, {"toy": "toy_mod"}, requires)
    return load_registry(entry_points=eps)


def test_register_by_class_takes_the_name_from_the_class(fake_dist):
    registry = toy_registry(fake_dist, "    register(Page)\n")
    component = registry.component("detector", "page")
    assert component.status == "ok" and component.provider == "toy-plugin"
    assert registry.get("detector", "page").__name__ == "Page"


def test_partner_by_class_takes_its_domain_from_the_class(fake_dist):
    source = TOY + "\n\n@hookimpl\ndef regime_register_partners(register):\n    register(Helper)\n"
    eps = fake_dist("toy-partners", {"toy_partners": source}, {"toy": "toy_partners"})
    registry = load_registry(entry_points=eps)
    assert registry.names("partner", domain="toy") == ["toy-helper"]
    assert registry.component("partner", "toy-helper", domain="toy").status == "ok"


def test_name_mismatch_is_an_error_at_registration(fake_dist):
    registry = toy_registry(fake_dist, "    register('other', Page)\n")
    status = registry.component("detector", "other").status
    assert status == "error: registered as 'other' but toy_mod:Page has name = 'page'"
    assert any("toy-plugin 1.0" in line and "'other'" in line for line in registry.problems())
    with pytest.raises(PluginError, match="registered as 'other'"):
        registry.get("detector", "other")


def test_class_without_a_name_is_an_error(fake_dist):
    registry = toy_registry(fake_dist, "    register(Nameless)\n    register('n', Nameless)\n")
    statuses = sorted(c.status for c in registry.components if c.kind == "detector")
    assert statuses == ["error: register(toy_mod:Nameless) without a name: the class has no "
                        "`name`", "error: registered as 'n' but toy_mod:Nameless has no name"]


def test_wrong_kind_is_an_error_at_registration(fake_dist):
    registry = toy_registry(fake_dist, "    register('keep', Keep)\n")
    assert registry.component("detector", "keep").status == (
        "error: toy_mod:Keep is not a Detector subclass (registered as a detector)")
    with pytest.raises(PluginError, match="not a Detector subclass"):
        registry.get("detector", "keep")


def test_lazy_target_of_the_wrong_kind_or_name_fails_at_load(fake_dist):
    registry = toy_registry(
        fake_dist, "    register('keep', 'toy_mod:Keep')\n    register('pager', 'toy_mod:Page')\n")
    assert registry.component("detector", "keep").status == "ok"  # not imported yet
    with pytest.raises(PluginError, match="toy-plugin 1.0: toy_mod:Keep is not a Detector"):
        registry.get("detector", "keep")
    assert registry.component("detector", "keep").status.startswith("error: toy_mod:Keep")
    with pytest.raises(PluginError, match="registered as 'pager' but toy_mod:Page has name"):
        registry.get("detector", "pager")
    assert len(registry.problems()) == 2


def test_unknown_name_names_the_plugin_that_failed_to_import(fake_dist):
    eps = fake_dist(
        "regime-foo",
        {"regime_foo": "raise ImportError('needs libfoo')\n"},
        {"foo": "regime_foo"},
    )
    registry = load_registry(entry_points=builtin_entry_points() + eps)
    with pytest.raises(PluginError) as info:
        registry.get("detector", "x")
    assert str(info.value).startswith(
        "unknown detector 'x': plugin 'foo' (regime-foo 1.0) failed to import: ImportError: "
        "needs libfoo")
    assert "known: " in str(info.value) and "oracle" in str(info.value)


def test_component_needing_a_missing_extra_is_unavailable_not_broken(fake_dist):
    registry = toy_registry(
        fake_dist,
        "    register(Page, extra='sim')\n    register('pg', 'toy_mod:Page', extra='light')\n",
        requires=('regime-no-such-dist==1.0; extra == "sim"', 'pluggy; extra == "light"',
                  'toy-plugin[sim]; extra == "all"'),
    )
    expected = ("unavailable: needs the toy-plugin[sim] extra (pip install 'toy-plugin[sim]'); "
                "not installed: regime-no-such-dist")
    assert registry.component("detector", "page").status == expected
    assert registry.component("detector", "pg").status == "ok"  # pluggy is installed
    assert registry.problems() == []
    with pytest.raises(PluginError, match=r"pip install 'toy-plugin\[sim\]'"):
        registry.get("detector", "page")
    from regime.core.registry import missing_for_extra

    assert missing_for_extra("toy-plugin", "all") == ["regime-no-such-dist"]


def test_every_builtin_component_loads_and_passes_its_checks():
    registry = load_registry(entry_points=builtin_entry_points())
    for component in registry.components:
        component.load()
    assert registry.problems() == []
    assert {c.version for c in registry.components} == {md.version("regime")}


def test_defaults_are_registered_by_plugins_not_named_by_core():
    registry = load_registry()
    assert {kind: registry.default(kind) for kind in ("domain", "detector", "adapter",
                                                      "backbone", "matrix-set")} == {
        "domain": "maniskill", "detector": "ua-tom", "adapter": "belief",
        "backbone": "state-mlp", "matrix-set": "paper"}
    marked = {(r["kind"], r["name"]) for r in registry.rows() if r.get("default")}
    assert marked == {("domain", "maniskill"), ("detector", "ua-tom"), ("adapter", "belief"),
                      ("backbone", "state-mlp"), ("matrix-set", "paper")}
    with pytest.raises(PluginError, match="no default metric is registered"):
        registry.default("metric")


def test_two_defaults_of_one_kind_are_a_problem_naming_both(fake_dist):
    eps = fake_dist(
        "other-adapter",
        {
            "other_adapter_mod": """
            from regime import hookimpl

            @hookimpl
            def regime_register_adapters(register):
                register("keep", "other_adapter_mod:Keep", default=True)
            """
        },
        {"other": "other_adapter_mod"},
    )
    registry = load_registry(entry_points=builtin_entry_points() + eps)
    message = "2 plugins register a default adapter: belief (regime), keep (other-adapter)"
    with pytest.raises(PluginError, match=re.escape(message)):
        registry.default("adapter")
    assert message in registry.problems()


def test_load_and_disable_plugins_choose_entry_points_by_name(monkeypatch):
    monkeypatch.setenv("REGIME_LOAD_PLUGINS", "control-detectors, adapters")
    registry = load_registry()
    assert set(registry.names("detector")) == {"oracle", "no-detect"}
    assert registry.names("domain") == []
    monkeypatch.setenv("REGIME_LOAD_PLUGINS", "")
    assert load_registry().components == []  # empty: none
    monkeypatch.delenv("REGIME_LOAD_PLUGINS")
    monkeypatch.setenv("REGIME_DISABLE_PLUGINS", "sequence-detectors")
    names = load_registry().names("detector")
    assert "gru" not in names and "oracle" in names and "ua-tom" in names


def test_hookspecs_kinds_and_the_docs_table_of_hooks_agree():
    """Every hookspec is a kind the registry collects and a row of docs/plugins.md's table
    of hooks, and the other way round."""
    from pathlib import Path

    from regime.core import hookspecs
    from regime.core.registry import KINDS

    specs = {name for name in dir(hookspecs) if name.startswith("regime_")}
    assert specs == set(KINDS.values())
    docs = (Path(__file__).resolve().parents[1] / "docs" / "plugins.md").read_text()
    rows = dict(re.findall(r"^\| ([\w-]+) \| `(regime_\w+)`", docs, re.M))
    assert rows == KINDS
