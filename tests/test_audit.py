"""`regime audit` and the regime.testing kit catch each contract breach in a small bad plugin
registered here, and pass a sound detector."""

import json
import re

import pytest
from oneline import one_line_error
from typer.testing import CliRunner

from regime.cli import app
from regime.core.registry import load_registry

pytest_plugins = ("pytester",)
runner = CliRunner()

BAD = """
import numpy as np
import torch
from torch import nn

from regime import (Detector, DetectorOutput, DomainIO, HeadOutput, LearnedDetector,
                    SequenceModel, hookimpl)


class Peek(Detector):
    '''Unprivileged, yet reads Truth whenever it is handed one.'''

    name = "peek"

    def reset(self, context):
        self.k = len(context.domain.partner_types)

    def step(self, obs, partner_action, truth=None):
        score = 0.0 if truth is None else float(truth.t >= 1)  # alarms whenever told
        return DetectorOutput(score, np.full(self.k, 1.0 / self.k))


class LatePeek(Detector):
    '''Unprivileged, yet reads Truth after step 40, beyond a short probe episode.'''

    name = "late-peek"

    def reset(self, context):
        self.k = len(context.domain.partner_types)

    def step(self, obs, partner_action, truth=None):
        score = 0.0 if truth is None or truth.t <= 40 else 1.0
        return DetectorOutput(score, np.full(self.k, 1.0 / self.k))


class Memoriser(Detector):
    '''Learns only its training episodes' change times (by episode seed) and gives
    switch_prob 1 exactly there: perfect on those episodes, blind on any other.'''

    name = "memoriser"

    def fit(self, data, fit):
        self.times = dict(zip(data.train.seeds.tolist(), data.train.switch_times.tolist()))

    def reset(self, context):
        self.k = len(context.domain.partner_types)
        self.at, self.t = self.times.get(context.seed), 0

    def step(self, obs, partner_action, truth=None):
        score = float(self.t == self.at)
        self.t += 1
        return DetectorOutput(score, np.full(self.k, 1.0 / self.k))


class Unseeded(Detector):
    '''Fits a bias from an unseeded generator, so no two fits agree.'''

    name = "unseeded"

    def fit(self, data, fit):
        self.bias = float(np.random.default_rng().random())

    def reset(self, context):
        self.k = len(context.domain.partner_types)

    def step(self, obs, partner_action, truth=None):
        return DetectorOutput(self.bias, np.full(self.k, 1.0 / self.k))


class Alias(Detector):
    '''Returns its running buffer itself as the embedding, then updates it in place: an
    output already handed back changes with later inputs.'''

    name = "alias"

    def reset(self, context):
        self.k = len(context.domain.partner_types)
        self.buffer = np.zeros(3)

    def step(self, obs, partner_action, truth=None):
        self.buffer *= 0.5
        self.buffer += np.asarray(obs[:3], dtype=float)
        return DetectorOutput(0.0, np.full(self.k, 1.0 / self.k), embedding=self.buffer)


class Leaky(Detector):
    '''Forgets to reset its statistic between episodes.'''

    name = "leaky"
    total = 0.0

    def reset(self, context):
        self.k = len(context.domain.partner_types)

    def step(self, obs, partner_action, truth=None):
        self.total += float(np.abs(obs).mean())
        return DetectorOutput(1.0 - np.exp(-self.total / 50), np.full(self.k, 1.0 / self.k))


class Head(SequenceModel):
    ahead = False  # read x_{t+1} in the full forward
    typed = False  # read the types whenever they are given

    def __init__(self, io, d_z):
        super().__init__(io)
        self.core = nn.Linear(d_z + io.d_act, 16)
        self.type_embed = nn.Embedding(len(io.domain.partner_types), 16)
        self.switch = nn.Linear(16, 1)

    def _out(self, x):
        h = torch.tanh(x)
        return HeadOutput(self.io.action(h), self.io.types(h), self.switch(h).squeeze(-1),
                          embedding=h)

    def forward(self, z, prev, types=None):
        x = self.core(torch.cat([z, self.io.embed_action(prev)], -1))
        if self.ahead:  # a centred window: position t also sees t + 1
            x = x + torch.cat([x[:, 1:], torch.zeros_like(x[:, :1])], 1)
        if self.typed and types is not None:
            x = x + self.type_embed(types)
        return self._out(x)

    def init_state(self):
        return None

    def step(self, state, z, prev, type_t=None):
        return self._out(self.core(torch.cat([z, self.io.embed_action(prev)], -1))), None


class ScaledHead(Head):
    '''Scales its switch logits by a statistic of the last training batch, kept as a plain
    attribute rather than a buffer: training sets it, a saved or cached state_dict lacks it.'''

    scale = 1.0

    def _out(self, x):
        out = super()._out(x)
        if self.training:
            self.scale = 1.0 + float(out.switch_logits.detach().abs().mean())
        out.switch_logits = out.switch_logits * self.scale
        return out


class Scaled(LearnedDetector):
    name = "scaled"

    def build_model(self, domain, d_z):
        return ScaledHead(DomainIO(domain, 8, 16, 16), d_z)


class Ahead(LearnedDetector):
    name = "ahead"

    def build_model(self, domain, d_z):
        model = Head(DomainIO(domain, 8, 16, 16), d_z)
        model.ahead = True
        return model


class Typed(LearnedDetector):
    name = "typed"

    def build_model(self, domain, d_z):
        model = Head(DomainIO(domain, 8, 16, 16), d_z)
        model.typed = True
        return model


class Forgetful(LearnedDetector):
    '''Keeps a fitted offset outside the model, so save/load loses it.'''

    name = "forgetful"

    def build_model(self, domain, d_z):
        self.offset = float(torch.randn(()))  # seeded by the fit context
        return Head(DomainIO(domain, 8, 16, 16), d_z)

    def step(self, obs, partner_action, truth=None):
        out = super().step(obs, partner_action, truth)
        logit = np.log(out.switch_prob) - np.log1p(-out.switch_prob) + self.offset
        out.switch_prob = float(1 / (1 + np.exp(-logit)))
        return out

    def forward_episodes(self, obs, prev, types=None):
        out = super().forward_episodes(obs, prev, types)
        out.switch_logits = out.switch_logits + self.offset
        return out


class Sound(LearnedDetector):
    name = "sound"

    def build_model(self, domain, d_z):
        return Head(DomainIO(domain, 8, 16, 16), d_z)


@hookimpl
def regime_register_detectors(register):
    for cls in (Peek, LatePeek, Memoriser, Unseeded, Alias, Leaky, Scaled, Ahead, Typed,
                Forgetful, Sound):
        register(cls)
"""


@pytest.fixture
def bad_plugins(fake_dist):
    fake_dist("regime-bad", {"regime_bad": BAD}, {"bad": "regime_bad"})


def audit(*args):
    result = runner.invoke(app, ["audit", *args, "--format", "json"])
    rows = json.loads(result.stdout) if result.stdout.strip() else []
    return result, rows


def failures(rows):
    return {(r["probe"], r["domain"], r["state"]): r for r in rows if r["result"] == "fail"}


def test_catches_a_detector_that_reads_truth_while_unprivileged(bad_plugins):
    result, rows = audit("peek")
    assert result.exit_code == 1
    failed = failures(rows)
    assert set(failed) == {("label-access", d, "fitted") for d in ("continuous", "discrete")}
    assert failed["label-access", "discrete", "fitted"]["deviation"] == 1.0
    assert "switch_prob" in failed["label-access", "discrete", "fitted"]["detail"]


def test_catches_a_model_that_looks_one_step_ahead_through_its_window(bad_plugins):
    result, rows = audit("ahead", "--param", "mode=window", "--domain", "continuous")
    assert result.exit_code == 1
    failed = failures(rows)
    assert set(failed) == {("causality", "continuous", s) for s in ("untrained", "fitted")}
    detail = failed["causality", "continuous", "untrained"]["detail"]
    assert "forward" in detail and re.search(r"cut (\d+): t=\1 ", detail)  # t sees t + 1
    assert failed["causality", "continuous", "untrained"]["deviation"] > 1e-3
    # in stream mode the streamed steps cannot see ahead, but the full forward differs
    result, rows = audit("ahead", "--domain", "discrete")
    assert {p for p, _, _ in failures(rows)} == {"causality", "stream-vs-full"}


def test_catches_an_eval_mode_forward_that_reads_types(bad_plugins):
    result, rows = audit("typed", "--domain", "discrete")
    assert result.exit_code == 1
    failed = failures(rows)
    assert set(failed) == {("label-access", "discrete", s) for s in ("untrained", "fitted")}
    assert "eval-mode model forward with random types" in \
        failed["label-access", "discrete", "untrained"]["detail"]


def test_probes_reach_past_every_switch_window(bad_plugins):
    result, rows = audit("late-peek")
    assert result.exit_code == 1
    failed = set(failures(rows))
    assert failed == {("label-access", d, "fitted") for d in ("continuous", "discrete")}
    result, rows = audit("late-peek", "--horizon", "32")  # short episodes never reach step 40
    assert result.exit_code == 0, result.output


def test_catches_a_detector_that_memorised_its_training_episodes(bad_plugins):
    result, rows = audit("memoriser")
    assert result.exit_code == 1
    failed = failures(rows)
    assert set(failed) == {("generalisation", d, "fitted") for d in ("continuous", "discrete")}
    detail = failed["generalisation", "continuous", "fitted"]["detail"]
    assert "100% of the episodes it was fitted on and 0% of fresh ones" in detail
    assert "did not generalise" in detail and "memorised" in detail


@pytest.fixture
def bad_plugins_loaded(bad_plugins):
    """The bad plugins, imported (torch with them) before `pytester` snapshots sys.modules:
    it forgets every module imported later, and torch cannot be imported twice."""
    load_registry()


def test_the_pytest_kit_catches_a_memoriser(bad_plugins_loaded, pytester):
    pytester.makepyfile(test_memoriser="""
        from regime.testing import DetectorConformance


        class TestMemoriser(DetectorConformance):
            detector = "memoriser"
            domains = ("continuous",)
            states = ("fitted",)
    """)
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=4, failed=1, skipped=2)  # not learned: two probes n/a
    result.stdout.fnmatch_lines(["*test_generalisation*", "*looks memorised*"])


def test_catches_an_output_changed_after_it_was_returned(bad_plugins):
    result, rows = audit("alias", "--domain", "continuous")
    assert result.exit_code == 1
    (failed,) = failures(rows).values()
    assert failed["probe"] == "causality" and "t=0 embedding" in failed["detail"]


def test_catches_state_kept_across_episodes(bad_plugins):
    result, rows = audit("leaky", "--domain", "discrete")
    assert result.exit_code == 1
    (failed,) = failures(rows).values()
    assert failed["probe"] == "determinism" and "switch_prob" in failed["detail"]
    assert "changed after another" in failed["detail"] and "repeats" not in failed["detail"]


def test_fits_that_differ_fail_determinism_alone(bad_plugins):
    result, rows = audit("unseeded", "--domain", "discrete")
    assert result.exit_code == 1
    (failed,) = failures(rows).values()  # not causality or label-access too
    assert failed["probe"] == "determinism"
    assert "two fits differ" in failed["detail"] and "agree" not in failed["detail"]


def test_catches_state_a_fit_keeps_outside_the_saved_weights(bad_plugins):
    # a checkpoint lacks the attribute training set, so only a fresh fit shows the loss
    result, rows = audit("scaled", "--domain", "continuous")
    assert result.exit_code == 1
    (failed,) = failures(rows).values()
    assert (failed["probe"], failed["state"]) == ("save-load", "fitted")
    assert "outside the saved weights" in failed["detail"]


def test_catches_fitted_state_that_save_load_loses(bad_plugins):
    result, rows = audit("forgetful", "--domain", "continuous")
    assert result.exit_code == 1
    assert set(failures(rows)) == {("save-load", "continuous", s) for s in ("untrained", "fitted")}


def test_a_sound_detector_passes_every_probe_that_applies(bad_plugins):
    result, rows = audit("sound")
    assert result.exit_code == 0, result.output
    assert {r["result"] for r in rows} == {"pass", "n/a"}
    assert [r["state"] for r in rows if r["result"] == "n/a"] == ["untrained"] * 2
    # two domains, untrained and fitted, seven probes (generalisation: fitted only)
    assert len(rows) == 2 * 2 * 7
    table = runner.invoke(app, ["audit", "sound", "--domain", "discrete", "--horizon", "16"])
    assert table.exit_code == 0 and "largest deviation" in table.stdout


def test_user_errors_are_one_line_exit_2(bad_plugins):
    for args, expected in [
        (["nope"], "audit: unknown detector 'nope'; known: "),
        (["sound", "--param", "window"], "--param: expected KEY=VALUE; got 'window'"),
        (["sound", "--param", "window=1"], "--param window: Input should be greater than or "
                                           "equal to 2; got 1"),
        (["sound", "--param", "color=red"], "--param color: Extra inputs are not permitted"),
        (["sound", "--domain", "mars"], "--domain: unknown domain 'mars'"),
        (["sound", "--horizon", "4"], "--horizon: expected at least 8 steps; got 4"),
    ]:
        line = one_line_error(runner.invoke(app, ["audit", *args]))
        assert line.startswith(expected), (args, line)
