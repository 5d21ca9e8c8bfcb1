"""The agent-model and changepoint detectors in window mode, whose T-step buffer must not look
ahead either (test_detector_contract.py covers every detector in stream mode)."""

from regime.testing import DetectorConformance


class TestWindowMode(DetectorConformance):
    detector = ("bocpd", "btom", "liam")
    params = {"mode": "window", "window": 8}
    states = ("untrained",)
