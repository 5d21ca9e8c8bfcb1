"""Open-loop comparison of detectors on one domain of a matrix
(`regime.core.benchmarks.speed.small_run`):
fit on training episodes, calibrate on validation episodes, score held-out open-loop episodes
(seeds disjoint from both). A measurement, never a selection: sweeps are `regime bench sweep`.

    python scripts/small_run.py MATRIX DOMAIN_LABEL DETECTOR [DETECTOR ...]
        [--train N] [--val N] [--test N] [--epochs N] [--seed S]

Prints one JSON row per detector. It uses only `small_run`, `load_matrix` and
`resolve_domain`, so running it with PYTHONPATH pointing at an older checkout measures that
checkout's detectors on the same episodes (docs/fidelity.md, "Issue 9").
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("matrix", type=Path)
    parser.add_argument("domain")
    parser.add_argument("detectors", nargs="+")
    for name, default in (("train", 48), ("val", 48), ("test", 48), ("epochs", 10), ("seed", 0)):
        parser.add_argument(f"--{name}", type=int, default=default)
    args = parser.parse_args(argv)

    import torch

    from regime.core.benchmarks.speed import small_run
    from regime.core.matrix import MatrixError, load_matrix, resolve_domain
    from regime.core.registry import load_registry

    torch.set_num_threads(1)
    registry = load_registry()
    try:
        matrix = load_matrix(args.matrix, registry)
    except MatrixError as exc:
        print("\n".join(exc.problems), file=sys.stderr)
        return 2
    entries = {d.key: d for d in matrix.domains}
    if args.domain not in entries:
        print(f"{args.matrix}: domain: expected one of {sorted(entries)}; got {args.domain!r}",
              file=sys.stderr)
        return 2
    unknown = [d for d in args.detectors if d not in registry.names("detector")]
    if unknown:
        print(f"detectors: unknown {unknown}; known: {sorted(registry.names('detector'))}",
              file=sys.stderr)
        return 2
    domain = resolve_domain(matrix, entries[args.domain], registry)
    rows = small_run(registry, domain, args.detectors, args.train, args.val, args.test,
                     args.epochs, args.seed)
    for row in rows:
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
