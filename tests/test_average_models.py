"""scripts/average_models.py: the weight average of two models of one configuration."""

from __future__ import annotations

import sys

import pytest
import torch

import iag
from iag.network.model import IAG, IAGConfig

from conftest import REPO
from test_object_gate import LIGHT

sys.path.insert(0, str(REPO / "scripts"))
import average_models  # noqa: E402


def test_every_float_tensor_is_the_weighted_mean(tmp_path):
    torch.manual_seed(0)
    a, b = IAG(IAGConfig(**LIGHT)), IAG(IAGConfig(**LIGHT))
    with torch.no_grad():
        for m in (a, b):  # BatchNorm statistics away from their defaults, so that they count too
            for name, buffer in m.named_buffers():
                if "running_var" in name:
                    buffer.uniform_(0.5, 2.0)
    iag.save_checkpoint(tmp_path / "a.pt", a, epoch=1)
    iag.save_checkpoint(tmp_path / "b.pt", b, epoch=1)
    assert average_models.main([str(tmp_path / "a.pt"), str(tmp_path / "b.pt"), "--weight", "0.25",
                                "--out", str(tmp_path / "ab.pt")]) == 0
    mixed = iag.load_model(tmp_path / "ab.pt").state_dict()
    sa, sb = a.state_dict(), b.state_dict()
    for key, value in mixed.items():
        expected = 0.75 * sa[key] + 0.25 * sb[key] if sa[key].is_floating_point() else sa[key]
        torch.testing.assert_close(value, expected, rtol=1e-6, atol=1e-7)


def test_models_of_two_configurations_are_refused(tmp_path, capsys):
    iag.save_checkpoint(tmp_path / "a.pt", IAG(IAGConfig(**LIGHT)), epoch=1)
    iag.save_checkpoint(tmp_path / "b.pt", IAG(IAGConfig(**{**LIGHT, "dim": 32})), epoch=1)
    assert average_models.main([str(tmp_path / "a.pt"), str(tmp_path / "b.pt"), "--weight", "0.5",
                                "--out", str(tmp_path / "ab.pt")]) == 2
    assert "the two models differ in configuration" in capsys.readouterr().err
    assert not (tmp_path / "ab.pt").exists()


def test_make_assets_averages_the_network_and_keeps_the_heads(tmp_path):
    import make_assets

    torch.manual_seed(0)
    gated = IAG(IAGConfig(object_gate=True, **LIGHT)).eval()
    plain = IAG(IAGConfig(**LIGHT)).eval()
    iag.save_checkpoint(tmp_path / "a.pt", gated, epoch=1)
    iag.save_checkpoint(tmp_path / "b.pt", plain, epoch=1)
    out = tmp_path / "out"
    out.mkdir()
    assert make_assets.main(["--model-only", "--from-model", str(tmp_path / "a.pt"), "--average-with", str(tmp_path / "b.pt"),
                             "--average-weight", "0.25", "--out", str(out)]) == 0
    written = iag.load_model(out / "demo_model.pt")
    assert written.config == gated.config
    sa, sb = gated.state_dict(), plain.state_dict()
    for key, value in written.state_dict().items():
        kept = key.startswith(("object_head.", "decoder.cls_head")) or not sa[key].is_floating_point()
        expected = sa[key] if kept else 0.75 * sa[key] + 0.25 * sb[key]
        torch.testing.assert_close(value, expected, rtol=1e-6, atol=1e-7)
