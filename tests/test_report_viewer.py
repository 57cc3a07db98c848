"""The 3D view's data (subsampled map, encoded arrays) and the vendored three.js."""

from __future__ import annotations

import base64
import hashlib
import json
import re

import numpy as np
import pytest

from ggd_flow.report import viewer


def decode(text: str, dtype: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype=np.dtype(dtype).newbyteorder("<"))


def test_sample_indices_are_a_seeded_sorted_subset():
    picked = viewer.sample_indices(200_000, 50_000)
    assert len(picked) == 50_000 and len(np.unique(picked)) == 50_000 and np.all(np.diff(picked) > 0)
    assert picked[-1] < 200_000 and np.array_equal(picked, viewer.sample_indices(200_000, 50_000))
    assert viewer.sample_indices(10, 50_000).tolist() == list(range(10))
    with pytest.raises(ValueError):
        viewer.sample_indices(10, -1)


def test_scene_payload_round_trips_and_frames_the_scene():
    estimate = np.column_stack([np.linspace(0, 1, 20), np.zeros(20), np.zeros(20)])  # [N, 3]
    points = np.random.default_rng(0).normal(size=(500, 3))  # [G, 3]
    colours = np.random.default_rng(1).random((500, 3))
    payload = viewer.scene_payload("walker", estimate, estimate + 0.1, points, colours)
    assert np.allclose(decode(payload["estimate"], "f4").reshape(-1, 3), estimate, atol=1e-6)
    assert np.allclose(decode(payload["points"], "f4").reshape(-1, 3), points, atol=1e-6)
    assert np.array_equal(decode(payload["colours"], "u1").reshape(-1, 3), np.rint(colours * 255))
    assert payload["counts"] == {"estimate": 20, "reference": 20, "points": 500}
    assert payload["up"] == list(viewer.WORLD_UP) and payload["radius"] > 0.5
    script = viewer.scene_script(payload)
    assert script.startswith("(window.ggdScenes = window.ggdScenes || {})[\"walker\"] = ")
    assert json.loads(script.split(" = ", 2)[-1].rstrip(";\n")) == payload


def test_scene_without_ground_truth_or_map_is_in_the_camera_frame():
    payload = viewer.scene_payload("images", np.zeros((3, 3)))
    assert "reference" not in payload and "points" not in payload
    assert payload["up"] == list(viewer.CAMERA_FRAME_UP) and payload["counts"]["points"] == 0


def test_vendored_three_matches_its_readme():
    readme = (viewer.VENDOR / "README.md").read_text()
    for name, digest in re.findall(r"\| `([^`]+)` \| `([0-9a-f]{64})` \|", readme):
        assert hashlib.sha256((viewer.VENDOR / name).read_bytes()).hexdigest() == digest, name
    assert f"three@{viewer.THREE_VERSION}" in readme
    assert "MIT License" in viewer.three_licence()


def test_import_map_serves_both_modules_inline():
    imports = json.loads(viewer.three_import_map())["imports"]
    assert set(imports) == {"three", "three/core"}
    module = base64.b64decode(imports["three"].split(",", 1)[1]).decode()
    assert viewer.CORE_IMPORT not in module and module.count("from 'three/core'") == 2
    assert all(url.startswith("data:text/javascript;base64,") for url in imports.values())
    assert "from 'three'" in viewer.viewer_module()
