"""The one training pipeline every learned detector uses, and the streaming base they share.

By concern: `scan` (the chunked linear scan), `model` (the SequenceModel protocol, HeadOutput,
DomainIO), `data` (episode sets as tensors, switch labels, batches), `loop` (the optimiser
loop and the paper's objective), `checkpoints` (verified state_dicts, backbone preparation),
`detector` (LearnedConfig, LearnedDetector). Plugins take these names from `regime`.
"""

from regime.core.training.checkpoints import data_key, load_state, save_state
from regime.core.training.data import (
    SequenceData,
    encode_backbone,
    sequence_data,
    switch_labels,
    visible_types,
)
from regime.core.training.detector import LearnedConfig, LearnedDetector
from regime.core.training.loop import objective, optimise
from regime.core.training.model import PARTS, DomainIO, HeadOutput, SequenceModel, fresh_parts
from regime.core.training.scan import linear_scan, linear_scan_loop

__all__ = [
    "PARTS",
    "DomainIO",
    "HeadOutput",
    "LearnedConfig",
    "LearnedDetector",
    "SequenceData",
    "SequenceModel",
    "data_key",
    "encode_backbone",
    "fresh_parts",
    "linear_scan",
    "linear_scan_loop",
    "load_state",
    "objective",
    "optimise",
    "save_state",
    "sequence_data",
    "switch_labels",
    "visible_types",
]
