"""Write the catalog of copy-paste training sequences for the motion model (``catalogs/davis_paste.yaml``):
one DAVIS object pasted onto another DAVIS sequence, a real background with its own moving object and a
second, pasted one (docs/gmm.md, "Copy-paste composites of the real sequences"). The ``ingest`` stage
generates each entry's frames into the data directory (a DAVIS entry's ``paste:`` key, docs/ingest.md).

Each background (the 14 DAVIS 2016 sequences, alphabetical) gets objects from the sequences 1, 3 and 5 places
after it in that list (cyclically), so that every cross-validation fold (``gmm_quality.py --folds 7
--paste-train``) keeps 22 composites whose background and object are both among its training sequences.
Coverage and drift are drawn from the seed; the same arguments write the same file::

    .venv/bin/python benchmarks/paste_sequences.py --catalog catalogs/davis_paste.yaml
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ggd_flow.motion.protocol import DAVIS_2016  # noqa: E402

OFFSETS = (1, 3, 5)
"""Object sequence = background's index + offset in the sorted DAVIS list (mod 14)."""


def composite_pairs(names=DAVIS_2016, offsets=OFFSETS) -> list[tuple[str, str]]:
    """(background, object) DAVIS names, every background with one object per offset."""
    ordered = sorted(names)
    return [(bg, ordered[(i + d) % len(ordered)]) for i, bg in enumerate(ordered) for d in offsets]


def catalog_text(seed: int = 0, coverage: tuple[float, float] = (0.05, 0.2), drift: tuple[float, float] = (0.1, 0.4)) -> str:
    """The catalog: entries ``paste_<background>__<object>`` over ``catalogs/davis.yaml``'s DAVIS root."""
    rng = np.random.default_rng(seed)
    lines = ["# Copy-paste composites for training the motion model: one DAVIS object pasted onto another DAVIS sequence.",
             "# Written by benchmarks/paste_sequences.py (docs/gmm.md, \"Copy-paste composites of the real sequences\").",
             "# Use after catalogs/davis.yaml: without 'path' each entry reads the DAVIS root of its davis_<sequence> entry",
             "# (the one &davis_root setting). The ingest stage generates the frames into the data directory.",
             "extend: true", "sequences:"]
    for k, (background, obj) in enumerate(composite_pairs()):
        share, reach = float(rng.uniform(*coverage)), float(rng.uniform(*drift))
        lines.append(f"  paste_{background}__{obj}: {{source: davis, sequence: {background}, "
                     f"paste: {{objects: [{obj}], coverage: {share!r}, drift: {reach!r}, seed: {seed * 1000 + k}}}}}")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--catalog", required=True, help="catalog file to write")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    Path(args.catalog).write_text(catalog_text(args.seed))
    print(f"wrote {len(composite_pairs())} composites to {args.catalog}")


if __name__ == "__main__":
    main()
