"""Shared fixtures: a private cache per test session and fake plugin distributions."""

from __future__ import annotations

import importlib.metadata as md
import os
import sys
import textwrap
from pathlib import Path

import pytest

# Hermetic cache (datasets, checkpoints, planner caches) shared by one test session.
if "REGIME_CACHE" not in os.environ or os.environ.get("REGIME_TEST_KEEP_CACHE") != "1":
    import tempfile

    os.environ["REGIME_CACHE"] = tempfile.mkdtemp(prefix="regime-test-cache-")

REPO = Path(__file__).resolve().parent.parent
# tests/kit.py holds helpers several test modules share
sys.path.insert(0, str(Path(__file__).resolve().parent))


def make_distribution(
    root: Path, dist: str, modules: dict[str, str], entry_points: dict[str, str],
    requires: tuple[str, ...] = (), version: str = "1.0",
) -> list[md.EntryPoint]:
    """Write an installed-looking distribution under root and return its regime entry points.
    `modules` maps a file path without .py ("mod", "pkg/__init__", "pkg/sub") to its source;
    `requires` are its Requires-Dist lines (e.g. 'x==1; extra == "sim"')."""
    root.mkdir(parents=True, exist_ok=True)
    for module, source in modules.items():
        path = root / f"{module}.py"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(source))
    info = root / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir(exist_ok=True)
    metadata = f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n"
    metadata += "".join(f"Requires-Dist: {line}\n" for line in requires)
    (info / "METADATA").write_text(metadata)
    lines = "\n".join(f"{name} = {target}" for name, target in entry_points.items())
    (info / "entry_points.txt").write_text(f"[regime]\n{lines}\n")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    (found,) = [d for d in md.distributions(path=[str(root)]) if d.metadata["Name"] == dist]
    return [ep for ep in found.entry_points if ep.group == "regime"]


@pytest.fixture
def fake_dist(tmp_path):
    """Fake distributions visible only during the test (sys.path and modules restored)."""
    made: list[str] = []
    roots: list[str] = []

    def factory(dist, modules, entry_points, requires=(), version="1.0"):
        made.extend(m.removesuffix("/__init__").replace("/", ".") for m in modules)
        roots.append(str(tmp_path / dist))
        return make_distribution(tmp_path / dist, dist, modules, entry_points, requires,
                                 version)

    yield factory
    for module in made:
        sys.modules.pop(module, None)
    for root in roots:
        while root in sys.path:
            sys.path.remove(root)
