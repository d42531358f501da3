"""A dataset's keypoint file (iag.data.keypoints.KeypointFile): the bundled SynthPIAD's holds what MediaPipe reads
on its images; the dataset, the explorer and the grounder take them from there without MediaPipe; a changed
image, another MediaPipe release's file or a damaged file is not used."""

from __future__ import annotations

import logging
import shutil

import numpy as np
import pytest
import torch
from PIL import Image

import iag
from iag.constants import SETTINGS
from iag.data import keypoints as kp
from iag.data.io import load_image, read_labelme_boxes
from iag.data.keypoints import KEYPOINT_FILE, BodyModelError, KeypointFile, Keypoints, body_feature
from iag.data.piad_dataset import PiadDataset
from iag.inference import Grounder

from conftest import ASSETS
from test_body_cue import a_pose, needs_mediapipe

BUNDLED = ASSETS / "synthpiad"


def missing():
    raise BodyModelError("the body cue needs mediapipe 0.10.14 (pip install 'iag-explore[body]'): gone")


def bundled_images() -> list:
    return sorted(p for s in SETTINGS for p in (BUNDLED / s / "Img").rglob("*.jpg"))


def same(a: Keypoints, b: Keypoints) -> bool:
    def equal(x, y):
        return (x is None and y is None) or (x is not None and y is not None and np.array_equal(x, y))
    return equal(a.pose, b.pose) and equal(a.pose_world, b.pose_world) and np.array_equal(a.hands, b.hands)


def test_the_bundled_file_names_every_bundled_image():
    known = KeypointFile.near(BUNDLED / "Seen")
    assert known is not None and len(known) == len(bundled_images())
    assert all(known.get(p) is not None for p in bundled_images())
    found = [known.get(p) for p in bundled_images()]
    assert sum(k.found for k in found) >= 0.5 * len(found)  # MediaPipe finds a body on most renders


@needs_mediapipe
def test_the_bundled_file_holds_what_mediapipe_reads():
    known = KeypointFile.near(BUNDLED)
    reader = kp.keypoint_reader()
    for path in bundled_images()[::7]:
        assert same(known.get(path), reader.read(load_image(path))), path


def test_a_written_file_reads_back(tmp_path):
    images = []
    for k in range(3):
        images.append(tmp_path / "Seen" / "Img" / f"Img_Test_Chair_sit_{k}.jpg")
        images[-1].parent.mkdir(parents=True, exist_ok=True)
        Image.new("RGB", (64, 48), (10 * k, 20, 30)).save(images[-1])
    person, nobody = a_pose(), kp.NO_KEYPOINTS
    hands_only = Keypoints(None, None, np.concatenate([person.hands, person.hands + 5]))
    given = {images[0]: person, images[1]: nobody, images[2]: hands_only}
    done = []
    path = KeypointFile.write(tmp_path, images, given.__getitem__, progress=lambda k, n: done.append((k, n)))
    assert path == tmp_path / KEYPOINT_FILE and done[-1] == (3, 3)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    known = KeypointFile.near(tmp_path / "Seen")
    for image, keypoints in given.items():
        assert same(known.get(image), keypoints)
    assert known.get(tmp_path / "elsewhere.jpg") is None
    with pytest.raises(BodyModelError, match="no images"):
        KeypointFile.write(tmp_path, [], given.__getitem__)


def test_a_changed_image_is_not_taken_from_the_file(tmp_path):
    root = tmp_path / "data"
    shutil.copytree(BUNDLED, root)
    image = sorted((root / "Seen" / "Img").rglob("*.jpg"))[0]
    known = KeypointFile.near(root)
    assert known.get(image) is not None
    Image.open(image).transpose(Image.Transpose.FLIP_LEFT_RIGHT).save(image)
    assert known.get(image) is None


def test_another_release_or_a_damaged_file_is_not_used_and_named(tmp_path, caplog):
    with np.load(BUNDLED / KEYPOINT_FILE) as data:
        arrays = dict(data)
    arrays["mediapipe"] = np.array("0.10.9")
    np.savez(tmp_path / KEYPOINT_FILE, **arrays)
    with caplog.at_level(logging.WARNING, logger="iag.data.keypoints"):
        assert KeypointFile.near(tmp_path) is None
    assert str(tmp_path / KEYPOINT_FILE) in caplog.text and "mediapipe 0.10.9" in caplog.text
    (tmp_path / KEYPOINT_FILE).write_bytes(b"not an npz file")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="iag.data.keypoints"):
        assert KeypointFile.near(tmp_path) is None
    assert str(tmp_path / KEYPOINT_FILE) in caplog.text


def test_the_dataset_takes_the_bundled_keypoints_without_mediapipe(monkeypatch):
    known = KeypointFile.near(BUNDLED)
    monkeypatch.setattr(kp, "keypoint_reader", missing)
    dataset = PiadDataset(BUNDLED, "Seen", "test", body=True)
    found = 0
    for index in range(0, len(dataset), 11):
        item = dataset[index]
        boxes = read_labelme_boxes(item["box_path"])
        expected = body_feature(known.get(item["image_path"]), boxes.subject, boxes.object)
        if expected is None:
            assert torch.isnan(item["body"]).all()
        else:
            found += 1
            np.testing.assert_array_equal(item["body"].numpy(), expected)
    assert found >= 3 and dataset.body_problem is None  # MediaPipe was never needed


def test_an_augmented_image_is_read_anew(monkeypatch):
    """A crop moves the body in the picture: its keypoints are MediaPipe's (here, missing: no body), never the file's."""
    monkeypatch.setattr(kp, "keypoint_reader", missing)
    dataset = PiadDataset(BUNDLED, "Seen", "train", body=True, augment=True, val_fraction=0.0)
    item = dataset[0]
    assert torch.isnan(item["body"]).all() and "gone" in dataset.body_problem


def test_the_explorer_takes_dataset_keypoints_from_the_file_and_reads_uploads(monkeypatch):
    from explorer.catalog import DatasetCatalog
    from explorer.context import ExplorerContext
    from explorer.uploads import read_image_upload

    reads = []

    class Reader:
        def read(self, image):
            reads.append(image.size)
            return a_pose()

    monkeypatch.setattr(kp, "keypoint_reader", lambda: Reader())
    context = ExplorerContext({"demo": Grounder(iag.load_model(ASSETS / "demo_model.pt"))},
                              DatasetCatalog.scan(BUNDLED, "Seen"))
    known = KeypointFile.near(BUNDLED)
    for item in context.catalog.images[:5]:
        image = context.dataset_image(item)
        assert same(context.keypoints(image).result(timeout=30), known.get(item.path))
    assert reads == []  # no dataset image needed MediaPipe
    upload = read_image_upload(_png(), "photo.png")
    assert same(context.keypoints(upload).result(timeout=30), a_pose()) and reads == [(80, 60)]


def _png() -> bytes:
    import io

    buffer = io.BytesIO()
    Image.new("RGB", (80, 60), (120, 90, 60)).save(buffer, format="PNG")
    return buffer.getvalue()


def test_write_keypoints_script_writes_the_file_and_names_a_folder_without_images(tmp_path, monkeypatch, capsys):
    import sys

    sys.path.insert(0, str(ASSETS.parent / "scripts"))
    import write_keypoints

    class Reader:
        def read(self, image):
            return a_pose()

    monkeypatch.setattr(write_keypoints, "keypoint_reader", lambda: Reader())
    root = tmp_path / "data"
    for setting in SETTINGS:
        (root / setting / "Img" / "Test" / "Chair" / "sit").mkdir(parents=True)
        Image.new("RGB", (64, 48), (1, 2, 3)).save(root / setting / "Img" / "Test" / "Chair" / "sit" / "Img_Test_Chair_sit_1.jpg")
    assert write_keypoints.main([str(root)]) == 0
    known = KeypointFile.near(root / "Seen")
    assert len(known) == 2 and same(known.get(root / "Unseen" / "Img" / "Test" / "Chair" / "sit" / "Img_Test_Chair_sit_1.jpg"), a_pose())
    capsys.readouterr()
    assert write_keypoints.main([str(tmp_path / "empty")]) == 2
    assert f"write_keypoints: error: {tmp_path / 'empty'}: no images" in capsys.readouterr().err
