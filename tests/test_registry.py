"""Plugin discovery: built-ins through entry points, broken and duplicate plugins reported."""

import importlib.metadata as md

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


def test_each_call_builds_a_fresh_manager():
    assert get_plugin_manager() is not get_plugin_manager()
