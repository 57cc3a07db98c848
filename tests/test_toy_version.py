"""The toy generator's output is pinned to its version string.

Stored toy sequences are re-rendered only when ``GENERATOR_VERSION`` changes (the stamp in
``toy.json``), so a change to the rendering that keeps the version would leave every existing data
directory with old frames that the pipeline still trusts. This test renders a small sequence and
compares it with the reference recorded for the current version. After an intended change of the
output: bump ``GENERATOR_VERSION`` in ``ggd_flow/toy/generator.py``, then rewrite the reference with

    .venv/bin/python tests/test_toy_version.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ggd_flow.toy import GENERATOR_VERSION, ToyConfig, generate

REFERENCE = Path(__file__).parent / "data" / "toy_reference.npz"
CONFIG = ToyConfig(seed=5, size=(24, 32), frames=6, movers=2)
KEPT_FRAMES = (0, 3, 5)


def render() -> dict[str, np.ndarray]:
    frames = [frame for frame in generate(CONFIG) if frame.index in KEPT_FRAMES]
    return {"rgb": np.stack([f.rgb for f in frames]), "mask": np.stack([f.mask for f in frames])}


def test_render_matches_the_reference_of_this_generator_version():
    reference = np.load(REFERENCE)
    assert str(reference["version"]) == GENERATOR_VERSION, (
        f"{REFERENCE} was recorded for generator version {reference['version']}, the code is version "
        f"{GENERATOR_VERSION}: rewrite it with `python tests/test_toy_version.py`"
    )
    current = render()
    # A grey level of slack per pixel for floating-point differences between platforms; a changed
    # rendering moves many pixels by tens of levels.
    colour_error = np.abs(current["rgb"].astype(int) - reference["rgb"].astype(int))
    assert colour_error.mean() < 0.5 and (colour_error > 2).mean() < 0.01, (
        f"the toy generator's frames changed (mean error {colour_error.mean():.2f} grey levels) but "
        f"GENERATOR_VERSION is still {GENERATOR_VERSION!r}: bump it so stored toy sequences are re-rendered, "
        "then rewrite the reference with `python tests/test_toy_version.py`"
    )
    assert (current["mask"] != reference["mask"]).mean() < 0.005, "the toy generator's masks changed; bump GENERATOR_VERSION"


def write_reference() -> None:
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, version=np.array(GENERATOR_VERSION), **render())
    print(f"wrote {REFERENCE} for generator version {GENERATOR_VERSION}")


if __name__ == "__main__":
    write_reference()
