"""Causality of the agent-model and changepoint detectors in stream and window modes.

(test_detector_contract.py covers every detector in stream mode on real episodes; this adds
the window mode, whose T-step buffer must not look ahead either.)"""

import numpy as np
import pytest
from kit import build_untrained, random_episode, stream

from regime import DomainInfo

MANISKILL = DomainInfo("maniskill-shape", 48, "continuous", 4,
                       ("helper", "competitor", "blocker", "passive"), ("s",), {}, 0.05)


@pytest.mark.parametrize("mode", ["stream", "window"])
@pytest.mark.parametrize("name", ["bocpd", "btom", "liam"])
def test_outputs_up_to_t_ignore_inputs_after_t(name, mode, tmp_path):
    det = build_untrained(name, MANISKILL, tmp_path, mode=mode, window=8)
    obs, prev = random_episode(MANISKILL, 40)
    obs2, prev2 = obs.copy(), prev.copy()
    obs2[21:] += 5.0
    prev2[21:] -= 3.0
    a, b = stream(det, obs, prev), stream(det, obs2, prev2)
    for x, y in zip(a[:21], b[:21], strict=True):
        assert x.switch_prob == y.switch_prob
        np.testing.assert_array_equal(x.type_probs, y.type_probs)
        np.testing.assert_array_equal(x.action_pred, y.action_pred)
    changed = [not np.array_equal(x.action_pred, y.action_pred)
               for x, y in zip(a[21:], b[21:], strict=True)]
    assert any(changed)  # the perturbation does reach later outputs
