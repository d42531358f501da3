"""What the explorer asks of the library goes through `Grounder` and the types it returns.

Each answer here is checked against the network's own tensors or an
independent computation, so a change on one side of the door shows here.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

import iag
from iag.errors import InputError
from iag.inference import Grounder, PreparedImage, image_tensor, object_regions
from iag.data.io import BoxPair


@pytest.fixture(scope="module")
def grounder() -> Grounder:
    torch.manual_seed(0)
    return iag.Grounder(iag.load_model(None), "cpu")


@pytest.fixture(scope="module")
def picture() -> Image.Image:
    rng = np.random.default_rng(3)
    return Image.fromarray(rng.integers(0, 255, size=(300, 400, 3), dtype=np.uint8))


def test_iag_exports_the_door():
    assert iag.Grounder is Grounder and iag.PreparedImage is PreparedImage
    for name in ("Grounder", "Grounding", "PreparedCloud", "PreparedImage"):
        assert name in iag.__all__


def test_prepare_tensor_equals_prepare_image(grounder, picture):
    boxes = BoxPair(object=(40.0, 30.0, 200.0, 250.0), subject=(10.0, 5.0, 390.0, 290.0))
    direct = grounder.prepare_image(picture, boxes)
    tensor = image_tensor(picture)
    from_tensor = Grounder.prepare_tensor(tensor, picture.size, boxes)
    for a, b in zip(direct[:3], from_tensor[:3]):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert from_tensor.boxes == direct.boxes and from_tensor.image_size == (400, 300)
    # The boxes are checked against the size given, as for an image.
    with pytest.raises(InputError, match="boxes"):
        Grounder.prepare_tensor(tensor, (100, 100), boxes)
    with pytest.raises(InputError, match=r"\[3, 224, 224\]"):
        Grounder.prepare_tensor(torch.zeros(3, 10, 10), picture.size, boxes)


def test_sa3_centres_are_the_encodings_deepest_centres(grounder):
    rng = np.random.default_rng(1)
    cloud = grounder.prepare_cloud(rng.normal(size=(3000, 3)).astype(np.float32))
    centres = cloud.sa3_centres
    assert centres.shape == (64, 3) and centres.dtype == np.float32 and cloud.num_centres == 64
    # Farthest point sampling picks centres among the network's points; each is one of them.
    network = cloud.network_points[0].T.numpy()
    nearest = np.min(np.linalg.norm(network[None] - centres[:, None], axis=2), axis=1)
    assert nearest.max() == 0.0
    # And they are what the network's own encoding holds (an independent encode of the same points).
    with torch.inference_mode():
        again = grounder.model.encode_points(cloud.network_points)
    np.testing.assert_array_equal(centres, again.levels[2][0][0].numpy())


def test_object_regions_follow_the_networks_roi(picture):
    boxes = BoxPair(object=(40.0, 30.0, 200.0, 250.0))
    prepared = Grounder.prepare_tensor(image_tensor(picture), picture.size, boxes)
    regions = prepared.object_regions
    np.testing.assert_array_equal(regions, object_regions(boxes.object, picture.size))
    # In network pixels the ROI's right edge is the scaled x2 plus half a cell of the 7x7 map (224 / 7 / 2 = 16).
    right_network_px = regions[:, 2].max() * 224 / picture.width
    assert right_network_px == pytest.approx(float(prepared.obj_box[2]) + 16.0)
    assert regions[:, 0].min() == 40.0 and regions[:, 1].min() == 30.0 and regions[:, 3].max() == 250.0
    # Clipped to the image on the right.
    wide = object_regions((300.0, 0.0, 399.0, 10.0), picture.size)
    assert wide[:, 2].max() == 400.0


# ---------------------------------------------------------------- the trunk's feature map, cached per image


class _TrunkCalls:
    """Counts forward passes of the image trunk (``model.img_encoder``)."""

    def __init__(self, model):
        self.calls = 0
        self.handle = model.img_encoder.register_forward_hook(lambda *_: setattr(self, "calls", self.calls + 1))

    def close(self):
        self.handle.remove()


def test_new_boxes_on_the_same_image_reuse_the_trunk_and_give_the_uncached_result():
    from iag.inference import image_tensor

    from pathlib import Path

    model = iag.load_model(Path(__file__).resolve().parents[1] / "assets" / "demo_model.pt")  # trained: boxes matter
    cached, uncached = Grounder(model), Grounder(model, feature_cache=0)
    rng = np.random.default_rng(0)
    picture = Image.fromarray(rng.integers(0, 255, (180, 240, 3), dtype=np.uint8))
    cloud = rng.normal(size=(2048, 3)).astype(np.float32)
    prepared_cloud = cached.prepare_cloud(cloud)
    tensor = image_tensor(picture)
    calls = _TrunkCalls(model)
    try:
        results = []
        for boxes in ("30,40,200,170;10,10,90,120", "35,40,210,175;12,14,95,120", "60,60,220,160"):
            image = Grounder.prepare_tensor(tensor, picture.size, boxes)
            results.append((cached.ground(image, prepared_cloud), uncached.ground(image, prepared_cloud)))
        trunk_runs = calls.calls
    finally:
        calls.close()
    assert trunk_runs == 1 + 3  # the cached grounder ran its trunk once; the uncached one each time
    for fast, slow in results:
        np.testing.assert_allclose(fast.heatmap, slow.heatmap, atol=1e-5)
        np.testing.assert_allclose(fast.logits, slow.logits, atol=1e-4)
    assert np.abs(results[0][0].logits - results[2][0].logits).max() > 1e-2  # the boxes do matter


def test_the_feature_cache_is_bounded_and_keyed_by_the_tensor_object():
    from iag.inference import image_tensor

    torch.manual_seed(1)
    model = iag.IAG(iag.IAGConfig(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25)).eval()
    grounder = Grounder(model, feature_cache=2)
    rng = np.random.default_rng(1)
    cloud = grounder.prepare_cloud(rng.normal(size=(2048, 3)).astype(np.float32))
    pictures = [Image.fromarray(rng.integers(0, 255, (100, 120, 3), dtype=np.uint8)) for _ in range(3)]
    tensors = [image_tensor(p) for p in pictures]
    calls = _TrunkCalls(model)
    try:
        for t in tensors:  # three images into a cache of two: the first is evicted
            grounder.ground(Grounder.prepare_tensor(t, (120, 100), "10,10,80,80"), cloud)
        assert calls.calls == 3 and len(grounder._features) == 2
        grounder.ground(Grounder.prepare_tensor(tensors[2], (120, 100), "5,5,60,70"), cloud)
        assert calls.calls == 3  # still cached
        grounder.ground(Grounder.prepare_tensor(tensors[0], (120, 100), "5,5,60,70"), cloud)
        assert calls.calls == 4  # evicted, computed again
        grounder.ground(Grounder.prepare_tensor(tensors[0].clone(), (120, 100), "5,5,60,70"), cloud)
        assert calls.calls == 5  # equal values, another tensor: not the same image to the cache
    finally:
        calls.close()


def test_without_photo_grounds_the_same_boxes_on_flat_grey(grounder, picture):
    boxes = BoxPair(object=(40.0, 30.0, 200.0, 250.0), subject=(10.0, 5.0, 390.0, 290.0))
    photo = grounder.prepare_image(picture, boxes)
    hidden = grounder.without_photo(photo)
    # The boxes, their network coordinates and the size are the photo's; the pixels are one grey.
    assert hidden.boxes == photo.boxes and hidden.image_size == photo.image_size
    torch.testing.assert_close(hidden.sub_box, photo.sub_box, rtol=0, atol=0)
    torch.testing.assert_close(hidden.obj_box, photo.obj_box, rtol=0, atol=0)
    grey = Image.new("RGB", picture.size, (128, 128, 128))
    by_hand = grounder.prepare_image(grey, boxes)
    torch.testing.assert_close(hidden.tensor, by_hand.tensor, rtol=0, atol=1e-6)
    cloud = grounder.prepare_cloud(np.random.default_rng(2).normal(size=(2048, 3)).astype(np.float32))
    np.testing.assert_allclose(grounder.ground(hidden, cloud).heatmap, grounder.ground(by_hand, cloud).heatmap,
                               rtol=0, atol=1e-5)
    # Every hidden photo shares one grey tensor, so its trunk features are computed once.
    assert grounder.without_photo(by_hand).tensor is hidden.tensor
    with pytest.raises(InputError, match="PreparedImage"):
        grounder.without_photo(picture)
