"""regime's conformance kit as a pytest plugin: the detector contract's probes as tests.

The plugin is registered through the `pytest11` entry point, so it is active in any pytest
run where regime is installed. To give a detector plugin the conformance suite, subclass
`DetectorConformance` in a test module:

    from regime.testing import DetectorConformance

    class TestCusum(DetectorConformance):
        detector = "cusum"  # a registered name, or a list of names
        params = {"drift": 0.5}

Every probe of `regime audit` (regime/core/conformance.py) becomes a test for each domain in
`domains` (the synthetic "continuous" and "discrete" ones, or a registered domain, whose
DomainInfo shapes the random episodes, `horizon` steps long) and each state in `states`
("untrained": a learned detector's seeded random weights; "fitted": a brief fit). The
detector is fitted on one set of episodes and probed on fresh ones it never saw; override
`splits(domain)` and `fresh(domain)` to do both with real episodes. A probe that does not
apply (save-load for a detector that is not learned) is skipped with its reason. Fixture:
`regime_registry`, the installed plugins, loaded once per session.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, ClassVar

import pytest

if TYPE_CHECKING:
    from regime.core.conformance import Subject
    from regime.core.dataset import EpisodeSet, Splits
    from regime.core.registry import Registry


class DetectorConformance:
    """Subclass as `Test...` and set `detector`; see the module docstring."""

    detector: ClassVar[str | Sequence[str]]
    params: ClassVar[dict[str, Any]] = {}
    domains: ClassVar[Sequence[str]] = ("continuous", "discrete")
    states: ClassVar[Sequence[str]] = ("untrained", "fitted")
    probes: ClassVar[Sequence[str] | None] = None  # None: every probe
    horizon: ClassVar[int | None] = None  # of synthetic episodes; None: a matrix's default

    def splits(self, domain: str) -> Splits | None:
        """Episodes for `domain` to fit on (train/val); None: synthetic episodes of the
        domain's shapes. Real splits need `fresh` episodes too."""
        return None

    def fresh(self, domain: str) -> EpisodeSet | None:
        """Episodes for `domain` drawn as `splits` were but from other seeds, which the fit
        never sees: the probes run on them (None with synthetic splits)."""
        return None

    def test_shapes(self, regime_subject: Subject) -> None:
        self._check(regime_subject, "shapes")

    def test_causality(self, regime_subject: Subject) -> None:
        self._check(regime_subject, "causality")

    def test_label_access(self, regime_subject: Subject) -> None:
        self._check(regime_subject, "label-access")

    def test_stream_equals_full_forward(self, regime_subject: Subject) -> None:
        self._check(regime_subject, "stream-vs-full")

    def test_determinism(self, regime_subject: Subject) -> None:
        self._check(regime_subject, "determinism")

    def test_save_load(self, regime_subject: Subject) -> None:
        self._check(regime_subject, "save-load")

    def test_generalisation(self, regime_subject: Subject) -> None:
        self._check(regime_subject, "generalisation")

    def _check(self, subject: Subject, probe: str) -> None:
        from regime.core.conformance import run_probe

        if self.probes is not None and probe not in self.probes:
            pytest.skip(f"{probe} is not among {type(self).__name__}.probes")
        result = run_probe(subject, probe)
        if result.status == "n/a":
            pytest.skip(result.detail)
        assert result.status == "pass", (
            f"{subject.name} on {subject.domain.name} ({subject.state}): {result.line()}")


def _cases(cls: type[DetectorConformance]) -> list[tuple[str, str, str]]:
    names = [cls.detector] if isinstance(cls.detector, str) else list(cls.detector)
    return [(n, d, s) for n in names for d in cls.domains for s in cls.states]


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    cls = metafunc.cls
    if "regime_subject" in metafunc.fixturenames and cls is not None and issubclass(
            cls, DetectorConformance):
        cases = _cases(cls)
        metafunc.parametrize("regime_subject", cases, indirect=True,
                             ids=["-".join(case) for case in cases])


@pytest.fixture(scope="session")
def regime_registry() -> Registry:
    """Every installed regime plugin (loaded once per test session)."""
    from regime.core.registry import load_registry

    return load_registry()


@pytest.fixture(scope="session")
def _regime_subjects() -> dict[tuple, Subject]:
    return {}


@pytest.fixture
def regime_subject(request: pytest.FixtureRequest, regime_registry: Registry,
                   _regime_subjects: dict, tmp_path_factory: pytest.TempPathFactory) -> Subject:
    """One (detector, domain, state) of a DetectorConformance class, shared by its probes
    (a fitted detector is trained once for the probes that share its checkpoint; determinism
    and save-load fit afresh)."""
    from regime.core.conformance import SYNTHETIC, Subject

    name, domain, state = request.param
    cls = type(request.instance)
    key = (cls, name, domain, state)
    if key not in _regime_subjects:
        splits = request.instance.splits(domain)
        if splits is not None:
            info = splits.train.domain
        elif domain in SYNTHETIC:
            info = SYNTHETIC[domain]
        else:
            from regime.core.benchmarks.speed import resolve_info

            info = resolve_info(regime_registry, domain)
        workdir = tmp_path_factory.mktemp(f"conformance-{name}-{domain}-{state}")
        _regime_subjects[key] = Subject(regime_registry, name, dict(cls.params), info, state,
                                        workdir, splits=splits,
                                        fresh=request.instance.fresh(domain),
                                        horizon=cls.horizon)
    return _regime_subjects[key]
