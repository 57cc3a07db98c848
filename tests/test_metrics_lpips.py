"""LPIPS (ggd_flow.metrics.lpips) against the lpips package's own outputs, and where its weights are looked for."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest
import torch

from ggd_flow.config import torch_hub_dir
from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.metrics.lpips import Lpips, build_lpips
from ggd_flow.metrics.lpips_weights import BACKBONE_FILES, lpips_files

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
from make_lpips_reference import rule_weights  # noqa: E402  (the fixture's weight rule, torch only)

FIXTURE = torch.load(DATA / "lpips_reference.pt", weights_only=True)


def weights(net: str) -> tuple[dict, dict]:
    """(torchvision-style backbone state, lpips-style heads state) regenerated from the fixture's rule."""
    backbone, heads = rule_weights(FIXTURE["nets"][net]["keys"])
    backbone["classifier.1.weight"] = torch.zeros(4, 9216)  # a whole torchvision checkpoint: the classifier is ignored
    return backbone, heads


@pytest.fixture(scope="module", params=["alex", "vgg"])
def net_and_model(request):
    return request.param, build_lpips(request.param, *weights(request.param))


def test_matches_the_lpips_package(net_and_model):
    net, model = net_and_model
    for case in FIXTURE["nets"][net]["cases"]:
        with torch.no_grad():
            distance = model(case["x"], case["y"])
            static_distance = model(case["x"], case["y"], case["static"])
            static_map = model.distance_map(torch.where(case["static"], case["x"], case["y"]), case["y"])
        torch.testing.assert_close(distance, case["distance"], rtol=1e-5, atol=1e-7)
        torch.testing.assert_close(static_distance, case["static_distance"], rtol=1e-5, atol=1e-7)
        torch.testing.assert_close(static_map, case["static_map"], rtol=1e-5, atol=1e-6)


def test_static_lpips_ignores_the_dynamic_pixels_of_the_render(net_and_model):
    _, model = net_and_model
    case = FIXTURE["nets"]["alex"]["cases"][0]
    garbage = torch.where(case["static"], case["x"], torch.rand_like(case["x"]))
    with torch.no_grad():
        assert float(model(garbage, case["y"], case["static"])) == pytest.approx(float(model(case["x"], case["y"], case["static"])))
        same = model(case["y"], case["y"], case["static"])
        nothing_static = model(case["x"], case["y"], torch.zeros_like(case["static"]))
    assert float(same) == pytest.approx(0.0, abs=1e-7) and torch.isnan(nothing_static).all()


def test_shapes_batch_and_dtype(net_and_model):
    _, model = net_and_model
    case = FIXTURE["nets"]["alex"]["cases"][1]
    x, y = case["x"].repeat(2, 1, 1, 1), case["y"].repeat(2, 1, 1, 1)
    with torch.no_grad():
        out = model(x, y)
        assert out.shape == (2,) and out.dtype == torch.float32
        assert model.distance_map(x, y).shape == (2, 1, *x.shape[2:])
        assert model.double()(x.double(), y.double()).dtype == torch.float64
    model.float()


def test_wrong_input_is_refused():
    model = Lpips("alex")
    x = torch.rand(1, 3, 32, 32)
    with pytest.raises(AssertionError, match=r"\[B, 3, H, W\]"):
        model(x, torch.rand(1, 3, 32, 31))
    with pytest.raises(AssertionError, match="static is"):
        model(x, x, torch.ones(1, 1, 32, 32))
    with pytest.raises(ValueError, match="squeeze"):
        Lpips("squeeze")


def test_bad_weights_name_every_problem():
    backbone, heads = weights("alex")
    backbone.pop("features.3.bias")
    heads["lin2.model.1.weight"] = torch.zeros(1, 7, 1, 1)
    backbone["features.13.weight"] = torch.zeros(1)
    with pytest.raises(InputDataError) as error:
        build_lpips("alex", backbone, heads, where="my.pth")
    message = str(error.value)
    assert "my.pth" in message and "missing features.3.bias" in message and "unexpected features.13.weight" in message
    assert "lin2.model.1.weight is (1, 7, 1, 1), expected (1, 384, 1, 1)" in message


def test_gradients_flow_to_the_render():
    backbone, heads = weights("alex")
    model = build_lpips("alex", backbone, heads).double()
    x = torch.rand(1, 3, 32, 32, dtype=torch.float64, requires_grad=True)  # AlexNet's smallest input is 31 pixels
    y = torch.rand(1, 3, 32, 32, dtype=torch.float64)
    static = torch.ones(1, 1, 32, 32, dtype=torch.bool)
    static[..., :8, :8] = False
    # fast mode (random projections of the Jacobian): the full one needs 6,144 float64 AlexNet passes.
    assert torch.autograd.gradcheck(lambda render: model(render, y, static), (x,), eps=1e-6, atol=1e-5, fast_mode=True)


def test_hub_dir_is_torchs(monkeypatch, tmp_path):
    for env in ({"TORCH_HOME": str(tmp_path / "th")}, {"XDG_CACHE_HOME": str(tmp_path / "xdg")}, {}):
        for name in ("TORCH_HOME", "XDG_CACHE_HOME"):
            monkeypatch.delenv(name, raising=False)
        for name, value in env.items():
            monkeypatch.setenv(name, value)
        assert torch_hub_dir() == Path(torch.hub.get_dir())


def test_weight_files_found_and_missing(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    assert lpips_files("none", None, None) is None
    files = lpips_files("alex", None, None)
    assert files.backbone == tmp_path / "hub" / "checkpoints" / BACKBONE_FILES["alex"] and not files.available()
    assert "no alex backbone at" in files.missing_reason() and "evaluate.lpips_backbone" in files.missing_reason()
    if importlib.util.find_spec("lpips") is None:
        assert files.heads is None and "pip install lpips" in files.missing_reason()
    heads = tmp_path / "alex_heads.pth"
    heads.write_bytes(b"x")
    files.backbone.parent.mkdir(parents=True)
    files.backbone.write_bytes(b"x")
    found = lpips_files("alex", None, str(heads))
    assert found.available() and found.missing_reason() == "" and found.existing() == [files.backbone, heads]
    with pytest.raises(CatalogError, match="evaluate.lpips_backbone is .*not a file"):
        lpips_files("alex", str(tmp_path / "nope.pth"), None)
    with pytest.raises(CatalogError, match="evaluate.lpips is 'squeeze'"):
        lpips_files("squeeze", None, None)
    assert os.environ["TORCH_HOME"] == str(tmp_path)
