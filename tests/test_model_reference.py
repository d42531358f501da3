"""The fast IAG network against the slow reference (tests/reference_iag.py), same weights."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import iag
import reference_iag as ref

from conftest import SAMPLES, SHARED
MANIFEST = SHARED / "spec" / "iag_state_dict_manifest.json"
needs_shared = pytest.mark.skipif(not MANIFEST.is_file(), reason=f"{SHARED} (spec and PIAD samples) is absent")

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


# ----------------------------------------------------------------------------
# State dicts
# ----------------------------------------------------------------------------


@needs_shared
def test_reference_state_dict_matches_the_published_manifest():
    manifest = json.loads(MANIFEST.read_text())
    state = ref.ReferenceIAG().state_dict()
    got = [(k, list(v.shape), str(v.dtype).removeprefix("torch.")) for k, v in state.items()]
    expected = [(t["key"], t["shape"], t["dtype"]) for t in manifest["tensors"]]
    assert len(got) == manifest["num_tensors"] == 391
    for i, (g, e) in enumerate(zip(got, expected)):
        assert g == e, f"tensor {i}: reference {g} vs manifest {e}"
    params = sum(v.numel() for k, v in state.items() if v.is_floating_point() and "running_" not in k)
    assert params == manifest["num_params"] == 20_506_772


def test_fast_model_has_the_reference_keys_and_shapes_in_order():
    fast = iag.load_model().state_dict()
    slow = ref.ReferenceIAG().state_dict()
    assert [(k, tuple(v.shape)) for k, v in fast.items()] == [(k, tuple(v.shape)) for k, v in slow.items()]


# ----------------------------------------------------------------------------
# Same weights, same outputs
# ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """(reference, fast) IAG in eval mode with the same random weights and BN statistics."""
    reference = ref.randomised_reference(seed=0, calibration_batches=1, calibration_points=1024)
    path = tmp_path_factory.mktemp("ckpt") / "random.pt"
    torch.save({"model": reference.state_dict(), "optimizer": {}, "Epoch": 0}, path)
    fast = iag.load_model(path)
    assert not fast.training and not reference.training
    return reference, fast


def piad_sample_inputs(stem: str, cloud: str):
    """One real PIAD pair as network inputs: img [1,3,224,224], xyz [1,3,2048], sub [1,4], obj [1,4]."""
    image = Image.open(SAMPLES / f"{stem}.jpg").convert("RGB")
    width, height = image.size
    pixels = np.asarray(image.resize((224, 224), Image.BILINEAR), dtype=np.float32) / 255.0
    img = ((pixels - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)[None]
    shapes = json.loads((SAMPLES / f"{stem}.json").read_text())["shapes"]
    boxes = {"subject": np.zeros(4, np.float32), "object": None}
    for shape in shapes:
        (x1, y1), (x2, y2) = shape["points"]
        box = [min(x1, x2) * 224 / width, min(y1, y2) * 224 / height, max(x1, x2) * 224 / width, max(y1, y2) * 224 / height]
        boxes[shape["label"]] = np.asarray(box, np.float32)
    rows = [line.split() for line in (SAMPLES / cloud).read_text().splitlines() if line.strip()]
    xyz = ref.piad_normalise(np.asarray([r[2:5] for r in rows], dtype=np.float64)).T[None]
    return tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in (img, xyz, boxes["subject"][None], boxes["object"][None]))


def compare(reference, fast, inputs, *, one_cloud: bool = False) -> None:
    """Every output of the fast model, from raw points and from an encoding, against the reference.

    With ``one_cloud`` the fast model encodes only the first cloud and grounds
    every image of the batch on it (the reference sees that cloud repeated).
    """
    img, xyz, sub, obj = inputs
    if one_cloud:
        xyz = xyz[:1].expand_as(xyz).contiguous()
    with torch.no_grad():
        expected = reference(img, xyz, sub, obj)
        direct = fast(img, xyz, sub, obj)
        cached = fast(img, fast.encode_points(xyz[:1] if one_cloud else xyz), sub, obj)
    # Not a vacuous comparison: the heatmap varies and is not saturated.
    assert expected.heatmap.std() > 0.01 and 0.0 < expected.heatmap.mean() < 1.0
    for label, got in (("from points", direct), ("from an encoding", cached)):
        diff = (got.heatmap - expected.heatmap).abs().max().item()
        assert diff <= 1e-3, f"{label}: heatmap max abs difference {diff:.3g}"
        for name in ("heatmap", "logits", "similarity", "f_ia", "i_align"):
            a, b = getattr(got, name), getattr(expected, name)
            assert a.shape == b.shape, f"{label}: {name} shape {tuple(a.shape)} vs {tuple(b.shape)}"
            # float32 through ~40 layers, BN folded or not: relative to the tensor's scale.
            scale = b.abs().max().item()
            err = (a - b).abs().max().item()
            assert err <= 1e-4 * max(scale, 1.0), f"{label}: {name} max abs difference {err:.3g} (scale {scale:.3g})"


def test_a_cloud_encoding_carries_its_cloud_only_projections_and_forward_uses_them(models):
    """Eval mode: F_p's projection into JRA's common space is made with the cloud, not per box change."""
    _, fast = models
    img, xyz, sub, obj = ref.random_inputs(seed=23, batch=1)
    with torch.no_grad():
        encoding = fast.encode_points(xyz)
        expected = fast.JRA.common_points(encoding.features())
        assert encoding.common is not None and torch.equal(encoding.common, expected)
        cached = fast(img, encoding, sub, obj)
        encoding.common = encoding.common * 0.5  # a different cached projection must change the result
        changed = fast(img, encoding, sub, obj)
    assert not torch.allclose(changed.heatmap, cached.heatmap)
    training = copy.deepcopy(fast).train()  # a copy: training mode moves the BatchNorm statistics
    with torch.no_grad():
        trained = training.encode_points(xyz.expand(2, -1, -1))  # batch statistics: nothing is kept
    assert trained.projected is None and trained.common is None


def test_fast_model_matches_reference_on_random_inputs(models):
    # Two samples, the second without a subject box.
    compare(*models, ref.random_inputs(seed=21, batch=2, zero_subject=(1,)))


def test_fast_model_matches_reference_with_other_point_counts_and_one_cached_cloud(models):
    # 1000 points; two images (one without a subject) re-grounded on one encoded cloud.
    compare(*models, ref.random_inputs(seed=22, batch=2, n=1000, zero_subject=(0,)), one_cloud=True)


@pytest.mark.skipif(not (SAMPLES / "Point_Test_Bag_1.txt").is_file(), reason=f"PIAD samples absent under {SAMPLES}")
def test_fast_model_matches_reference_on_a_real_piad_pair(models):
    compare(*models, piad_sample_inputs("Img_Test_Bag_lift_1", "Point_Test_Bag_1.txt"))


# ----------------------------------------------------------------------------
# Same weights, same gradients
# ----------------------------------------------------------------------------


def test_every_parameter_gets_the_reference_gradient_in_a_training_step(models, tmp_path):
    """One training step's loss (train mode: batch statistics, nothing folded) back-propagated through
    both networks: the gradient of every parameter equals the plain reference's.

    In float64, so that the comparison is of the arithmetic and not of rounding: in float32 the
    batch-statistics BatchNorms amplify rounding to about 1% in some point-branch gradients.
    """
    from iag.train.losses import iag_loss

    reference, _ = models
    path = tmp_path / "same.pt"
    torch.save({"model": reference.state_dict(), "optimizer": {}, "Epoch": 0}, path)
    fast = iag.load_model(path).double()
    slow = ref.ReferenceIAG()
    slow.load_state_dict(reference.state_dict())
    slow = slow.double()
    img, xyz, sub, obj = (t.double() for t in ref.random_inputs(seed=31, batch=2, zero_subject=(1,)))
    generator = torch.Generator().manual_seed(31)
    labels = (torch.rand(2, xyz.shape[-1], generator=generator) ** 3).double()  # soft maps, mostly low
    affordance = torch.tensor([3, 11])
    grads, losses = {}, {}
    for name, net in (("fast", fast), ("slow", slow)):
        net.train()
        net.zero_grad(set_to_none=True)
        loss = iag_loss(net(img, xyz, sub, obj), labels, affordance).total
        loss.backward()
        losses[name] = loss.item()
        grads[name] = {k: p.grad for k, p in net.named_parameters()}
    assert losses["fast"] == pytest.approx(losses["slow"], rel=1e-10)
    assert grads["fast"].keys() == grads["slow"].keys()
    checked = 0
    for key, expected in grads["slow"].items():
        got = grads["fast"][key]
        if key.startswith("img_encoder.model.fc."):  # the published trunk's unused classifier
            assert got is None and expected is None
            continue
        assert got is not None and expected is not None, key
        scale = expected.abs().max().item()
        err = (got - expected).abs().max().item()
        assert err <= 1e-8 * max(scale, 1e-3), f"{key}: gradient max abs difference {err:.3g} (scale {scale:.3g})"
        checked += 1
    assert checked == len(grads["slow"]) - 2 == 230  # every parameter tensor but fc.weight and fc.bias
