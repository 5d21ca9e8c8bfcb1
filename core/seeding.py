"""Seeds derived from content, so results never depend on worker count or order."""

import hashlib

import numpy as np


def derive_seed(*parts: object) -> int:
    """A 31-bit seed from any parts (hashes, indices, split names)."""
    digest = hashlib.sha256("/".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def rng(*parts: object) -> np.random.Generator:
    return np.random.default_rng(derive_seed(*parts))
