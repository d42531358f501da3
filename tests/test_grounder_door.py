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
from iag.io import BoxPair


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
