"""PiadDataset on the real PIAD samples and on small PIAD-format trees built from them."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image, ImageDraw

import iag.data.piad_dataset
from iag.constants import AFFORDANCES, IMAGENET_MEAN, IMAGENET_STD
from iag.data.augment import ZOOM_OUT_MAX, mirror_with_boxes, random_crop_keeping_boxes, zoom_out_with_boxes
from iag.data.piad_dataset import PiadDataset
from iag.data.collate import collate
from iag.data.piad_files import parse_image_name
from iag.errors import DatasetError, InputError
from iag.data.io import BoxPair

from conftest import SAMPLES
needs_samples = pytest.mark.skipif(not SAMPLES.is_dir(), reason=f"real PIAD samples not found at {SAMPLES}")

IMAGES = {"Bag": "Img_Test_Bag_lift_1", "Chair": "Img_Test_Chair_sit_1"}
CLOUDS = {"Bag": "Point_Test_Bag_1", "Chair": "Point_Test_Chair_1"}


# ------------------------------------------------------------------ tree builders


def place(root: Path, setting: str, kind: str, split: str, name: str, source: Path) -> Path:
    """Copy ``source`` to where PIAD keeps a file called ``name``; return the new path."""
    fields = Path(name).stem.split("_")
    if kind == "Point":
        folder = root / setting / "Point" / split / fields[-2]
    else:
        folder = root / setting / kind / split / fields[-3] / fields[-2]
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / name
    shutil.copyfile(source, target)
    return target


def build_tree(root: Path, *, train_copies: int = 3, setting: str = "Seen") -> dict[str, list[Path]]:
    """A PIAD tree from the real samples: 2 test pairs, 2*train_copies train images, 2 clouds per class."""
    files: dict[str, list[Path]] = {"Img_Test": [], "Box_Test": [], "Point_Test": [], "Img_Train": [], "Box_Train": [], "Point_Train": []}
    for cls in ("Bag", "Chair"):
        stem = IMAGES[cls]
        files["Img_Test"].append(place(root, setting, "Img", "Test", f"{stem}.jpg", SAMPLES / f"{stem}.jpg"))
        files["Box_Test"].append(place(root, setting, "Box", "Test", f"{stem}.json", SAMPLES / f"{stem}.json"))
        files["Point_Test"].append(place(root, setting, "Point", "Test", f"{CLOUDS[cls]}.txt", SAMPLES / f"{CLOUDS[cls]}.txt"))
        train_stem = stem.replace("_Test_", "_Train_")[: -len("_1")]
        for n in range(1, train_copies + 1):
            files["Img_Train"].append(place(root, setting, "Img", "Train", f"{train_stem}_{n}.jpg", SAMPLES / f"{stem}.jpg"))
            files["Box_Train"].append(place(root, setting, "Box", "Train", f"{train_stem}_{n}.json", SAMPLES / f"{stem}.json"))
        for n in (1, 2):
            name = f"Point_Train_{cls}_{n}.txt"
            files["Point_Train"].append(place(root, setting, "Point", "Train", name, SAMPLES / f"{CLOUDS[cls]}.txt"))
    return files


def write_lists(root: Path, files: dict[str, list[Path]], style: str = "relative", setting: str = "Seen", prefix: str = "") -> None:
    """Write the six lists under root/<setting>/: lines relative to ``root`` (with ``prefix``) or absolute."""
    for name, paths in files.items():
        if style == "absolute":
            lines = [str(p.resolve()) for p in paths]
        else:
            lines = [prefix + p.relative_to(root).as_posix() for p in paths]
        (root / setting / f"{name}.txt").write_text("\n".join(lines) + "\n")


@pytest.fixture
def tree(tmp_path):
    if not SAMPLES.is_dir():
        pytest.skip(f"real PIAD samples not found at {SAMPLES}")
    root = tmp_path / "Data"
    files = build_tree(root)
    write_lists(root, files)
    return root, files


def unnormalise(img: torch.Tensor) -> np.ndarray:
    """``[3, 224, 224]`` network image back to ``[224, 224, 3]`` in [0, 255]."""
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return ((img * std + mean) * 255).permute(1, 2, 0).numpy()


def json_boxes(path: Path) -> tuple[list[float], list[float] | None, int, int]:
    doc = json.loads(path.read_text())
    boxes = {s["label"]: s["points"] for s in doc["shapes"]}

    def flat(points):
        (x1, y1), (x2, y2) = points
        return [min(x1, x2), min(y1, y2), max(x1, x2), max(y1, y2)]

    sub = flat(boxes["subject"]) if "subject" in boxes else None
    return flat(boxes["object"]), sub, doc["imageWidth"], doc["imageHeight"]


# ------------------------------------------------------------------ real samples


@needs_samples
def test_real_samples_parse_to_shapes_labels_and_boxes(tree):
    root, files = tree
    data = PiadDataset(root, "Seen", "test")
    assert len(data) == 2 and data.skipped == 0
    expected_columns = {"Bag": {"grasp", "contain", "lift", "open"}, "Chair": {"sit", "support", "move"}}
    for i, cls in enumerate(("Bag", "Chair")):
        item = data[i]
        assert item["object_class"] == cls
        assert item["img"].shape == (3, 224, 224) and item["img"].dtype == torch.float32
        assert item["points"].shape == (1, 3, 2048) and item["labels"].shape == (1, 2048)
        raw = np.loadtxt(SAMPLES / f"{CLOUDS[cls]}.txt", usecols=range(2, 22))
        nonzero = {AFFORDANCES[k] for k in np.flatnonzero(raw[:, 3:].max(0) > 0)}
        assert nonzero == expected_columns[cls]
        affordance = parse_image_name(IMAGES[cls])[1]
        assert item["affordance_name"] == affordance and int(item["affordance"]) == AFFORDANCES.index(affordance)
        np.testing.assert_allclose(item["labels"][0].numpy(), raw[:, 3 + AFFORDANCES.index(affordance)], atol=1e-7)
        centred = raw[:, :3] - raw[:, :3].mean(0)
        expected_points = centred / np.linalg.norm(centred, axis=1).max()
        np.testing.assert_allclose(item["points"][0].numpy().T, expected_points, atol=1e-6)
        obj, sub, width, height = json_boxes(SAMPLES / f"{IMAGES[cls]}.json")
        scale = np.array([224 / width, 224 / height] * 2)
        np.testing.assert_allclose(item["obj_box"].numpy(), np.array(obj) * scale, rtol=1e-6)
        np.testing.assert_allclose(item["sub_box"].numpy(), np.array(sub) * scale, rtol=1e-6)
        with Image.open(SAMPLES / f"{IMAGES[cls]}.jpg") as im:
            assert im.size == (width, height)
        assert float(item["image_aspect"]) == pytest.approx(width / height, rel=1e-6)
        np.testing.assert_array_equal(item["point_index"][0].numpy(), np.arange(2048))


@needs_samples
def test_test_pairs_follow_list_lines(tree):
    root, files = tree
    data = PiadDataset(root, "Seen", "test")
    for k in range(2):
        item = data[k]
        assert Path(item["image_path"]) == files["Img_Test"][k]
        assert Path(item["box_path"]) == files["Box_Test"][k]
        assert [Path(p) for p in item["cloud_paths"]] == [files["Point_Test"][k]]


# ------------------------------------------------------------------ resolution


def items_of(data: PiadDataset) -> list[tuple[str, tuple[str, ...]]]:
    out = []
    for i in range(len(data)):
        item = data[i]
        out.append((Path(item["image_path"]).resolve().as_posix(), tuple(Path(p).resolve().as_posix() for p in item["cloud_paths"])))
    return out


@needs_samples
@pytest.mark.parametrize("style", ["authors", "absolute", "relative_to_setting"])
def test_list_styles_resolve_to_the_same_pairs(tmp_path, style):
    root = tmp_path / "Data"
    files = build_tree(root)
    write_lists(root, files)
    reference = items_of(PiadDataset(root, "Seen", "test"))
    if style == "authors":
        write_lists(root, files, prefix="Data/")  # lines 'Data/Seen/Img/...' as the authors' lists
    elif style == "absolute":
        write_lists(root, files, style="absolute")
    else:
        for name, paths in files.items():
            (root / "Seen" / f"{name}.txt").write_text("\n".join(p.relative_to(root / "Seen").as_posix() for p in paths))
    for given in (root, root / "Seen"):
        assert items_of(PiadDataset(given, "Seen", "test")) == reference


@needs_samples
def test_authors_lines_resolve_in_a_renamed_folder(tmp_path):
    root = tmp_path / "PIAD_copy"
    files = build_tree(root)
    write_lists(root, files, prefix="Data/")
    data = PiadDataset(root, "Seen", "test")
    assert [Path(p) for p in data[0]["cloud_paths"]] == [files["Point_Test"][0]]


@needs_samples
def test_tree_without_lists_builds_them_from_names(tmp_path):
    root = tmp_path / "Data"
    files = build_tree(root)
    # Two test clouds for Bag: images of a class take that class's clouds in turn.
    place(root, "Seen", "Point", "Test", "Point_Test_Bag_2.txt", SAMPLES / "Point_Test_Bag_1.txt")
    place(root, "Seen", "Img", "Test", "Img_Test_Bag_lift_2.jpg", SAMPLES / "Img_Test_Bag_lift_1.jpg")
    place(root, "Seen", "Box", "Test", "Img_Test_Bag_lift_2.json", SAMPLES / "Img_Test_Bag_lift_1.json")
    test = PiadDataset(root, "Seen", "test")
    pairs = [(Path(i).name, Path(c[0]).name) for i, c in items_of(test)]
    assert pairs == [
        ("Img_Test_Bag_lift_1.jpg", "Point_Test_Bag_1.txt"),
        ("Img_Test_Bag_lift_2.jpg", "Point_Test_Bag_2.txt"),
        ("Img_Test_Chair_sit_1.jpg", "Point_Test_Chair_1.txt"),
    ]
    assert items_of(PiadDataset(root, "Seen", "test")) == items_of(test)  # deterministic
    train = PiadDataset(root / "Seen", "Seen", "train", val_fraction=0.0)
    assert len(train) == len(files["Img_Train"])
    assert train.stats()["clouds_per_object"] == {"Bag": 2, "Chair": 2}


def test_missing_root_and_setting(tmp_path):
    with pytest.raises(DatasetError, match="no such folder"):
        PiadDataset(tmp_path / "nowhere", "Seen", "test")
    (tmp_path / "Seen").mkdir()
    with pytest.raises(DatasetError, match="is the Seen folder, but setting 'Unseen'"):
        PiadDataset(tmp_path / "Seen", "Unseen", "test")
    (tmp_path / "Seen").rmdir()
    (tmp_path / "Unseen").mkdir()
    with pytest.raises(DatasetError, match="no Seen/ folder"):
        PiadDataset(tmp_path, "Seen", "test")
    with pytest.raises(DatasetError, match="no PIAD images"):
        PiadDataset(tmp_path / "Unseen", "Unseen", "test")


@needs_samples
def test_missing_list_is_named(tree):
    root, _ = tree
    (root / "Seen" / "Box_Test.txt").unlink()
    with pytest.raises(DatasetError, match="Box_Test.txt: missing split list"):
        PiadDataset(root, "Seen", "test")


@pytest.mark.parametrize(
    "arguments, match",
    [
        ({"setting": "Both"}, "setting"),
        ({"split": "dev"}, "split"),
        ({"pairs_per_image": 0}, "pairs_per_image"),
        ({"val_fraction": 1.0}, "val_fraction"),
        ({"split": "val", "val_fraction": 0.0}, "val_fraction"),
        ({"corruption": "blur"}, "unknown kind"),
        ({"corruption": ("dropout", 1.5)}, "out of range"),
        ({"corruption": ("dropout",)}, "expected 'KIND"),
    ],
)
def test_bad_arguments(tmp_path, arguments, match):
    with pytest.raises(InputError, match=match):
        PiadDataset(tmp_path, **arguments)


# ------------------------------------------------------------------ training pairing


@needs_samples
def test_train_pairs_clouds_of_the_image_class_and_changes_per_epoch(tmp_path):
    root = tmp_path / "Data"
    files = build_tree(root, train_copies=4)
    for n in (3, 4, 5):  # more Bag clouds, so epochs can differ
        files["Point_Train"].append(place(root, "Seen", "Point", "Train", f"Point_Train_Bag_{n}.txt", SAMPLES / "Point_Test_Bag_1.txt"))
    write_lists(root, files)
    data = PiadDataset(root, "Seen", "train", pairs_per_image=2, val_fraction=0.0, seed=3)
    assert len(data) == 8
    by_epoch = []
    for epoch in range(4):
        data.set_epoch(epoch)
        clouds = []
        for i in range(len(data)):
            item = data[i]
            assert item["points"].shape == (2, 3, 2048) and item["labels"].shape == (2, 2048)
            assert all(f"_{item['object_class']}_" in Path(p).name for p in item["cloud_paths"])
            assert len(set(item["cloud_paths"])) == 2  # without replacement when the class has enough
            clouds.append(tuple(item["cloud_paths"]))
        by_epoch.append(clouds)
    assert len(set(map(tuple, by_epoch))) > 1  # pairing drawn again per epoch
    data.set_epoch(1)
    again = [tuple(data[i]["cloud_paths"]) for i in range(len(data))]
    assert again == by_epoch[1]  # and reproducible


@needs_samples
def test_validation_split_is_held_out_and_fixed(tmp_path):
    root = tmp_path / "Data"
    files = build_tree(root, train_copies=5)
    write_lists(root, files)
    train = PiadDataset(root, "Seen", "train", val_fraction=0.3, seed=1)
    val = PiadDataset(root, "Seen", "val", val_fraction=0.3, seed=1)
    train_images = {train[i]["image_path"] for i in range(len(train))}
    val_images = {val[i]["image_path"] for i in range(len(val))}
    assert len(val) == 3 and len(train) == 7
    assert not train_images & val_images
    assert train_images | val_images == {str(p) for p in files["Img_Train"]}
    first = [(val[i]["cloud_paths"], val[i]["obj_box"]) for i in range(len(val))]
    val.set_epoch(5)
    second = [(val[i]["cloud_paths"], val[i]["obj_box"]) for i in range(len(val))]
    assert [c for c, _ in first] == [c for c, _ in second]
    assert all(torch.equal(a, b) for (_, a), (_, b) in zip(first, second))  # no augmentation
    assert all(item[0] and len(item[0]) == 1 for item in first)
    other = PiadDataset(root, "Seen", "val", val_fraction=0.3, seed=1)
    assert {other[i]["image_path"] for i in range(len(other))} == val_images


@needs_samples
def test_point_files_are_parsed_once_per_instance(tree, monkeypatch):
    root, _ = tree
    calls = []
    original = iag.data.piad_dataset.read_piad_points

    def counting(path, **kwargs):
        calls.append(Path(path))
        return original(path, **kwargs)

    monkeypatch.setattr(iag.data.piad_dataset, "read_piad_points", counting)
    data = PiadDataset(root, "Seen", "train", val_fraction=0.0)
    for epoch in range(3):
        data.set_epoch(epoch)
        for i in range(len(data)):
            data[i]
    assert len(calls) == 4 and len(set(calls)) == 4
    PiadDataset(root, "Seen", "train", val_fraction=0.0)
    assert len(calls) == 8  # a second instance keeps its own cache


@needs_samples
def test_collate_and_dataloader(tree):
    root, _ = tree
    data = PiadDataset(root, "Seen", "train", val_fraction=0.0, pairs_per_image=2)
    loader = torch.utils.data.DataLoader(data, batch_size=3, collate_fn=collate, shuffle=False)
    batch = next(iter(loader))
    assert batch["img"].shape == (3, 3, 224, 224)
    assert batch["points"].shape == (3, 2, 3, 2048)
    assert batch["labels"].shape == (3, 2, 2048)
    assert batch["sub_box"].shape == (3, 4) and batch["affordance"].shape == (3,)
    assert batch["affordance"].dtype == torch.long
    assert isinstance(batch["image_path"], list) and len(batch["cloud_paths"]) == 3
    assert batch["object_class"] == [data[i]["object_class"] for i in range(3)]


@needs_samples
def test_stats(tree):
    root, _ = tree
    stats = PiadDataset(root, "Seen", "train", val_fraction=0.0).stats()
    assert stats["items"] == 6
    assert stats["images_per_object"] == {"Bag": 3, "Chair": 3}
    assert stats["images_per_affordance"] == {"lift": 3, "sit": 3}
    assert stats["clouds_per_object"] == {"Bag": 2, "Chair": 2}
    test_stats = PiadDataset(root, "Seen", "test").stats()
    assert test_stats["items"] == 2 and test_stats["clouds"] == 2


@needs_samples
def test_corruption_keeps_labels_with_points(tree):
    root, _ = tree
    plain = PiadDataset(root, "Seen", "test")
    broken = PiadDataset(root, "Seen", "test", corruption="partial:0.4", corruption_seed=2)
    item, base = broken[0], plain[0]
    index = item["point_index"][0]
    assert len(torch.unique(index)) == 2048 - round(0.4 * 2048)
    torch.testing.assert_close(item["labels"][0], base["labels"][0][index])
    points = item["points"][0].T.double()
    assert points.mean(0).abs().max() < 1e-5
    assert points.norm(dim=1).max() == pytest.approx(1.0, abs=1e-5)
    again = PiadDataset(root, "Seen", "test", corruption=("partial", 0.4), corruption_seed=2)[0]
    assert torch.equal(again["points"], item["points"])


# ------------------------------------------------------------------ augmentation


def coloured_sample(folder: Path, stem: str, size=(320, 200), obj=(200, 60, 290, 150), sub=(20, 30, 120, 180)) -> tuple[Path, Path]:
    """An image with a red object box and a blue subject box on white, and its LabelMe JSON."""
    image = Image.new("RGB", size, (255, 255, 255))
    draw = ImageDraw.Draw(image)
    draw.rectangle([obj[0], obj[1], obj[2] - 1, obj[3] - 1], fill=(255, 0, 0))
    if sub is not None:
        draw.rectangle([sub[0], sub[1], sub[2] - 1, sub[3] - 1], fill=(0, 0, 255))
    image_path = folder / f"{stem}.jpg"
    image.save(image_path, quality=98)
    shapes = [{"label": "object", "points": [[obj[0], obj[1]], [obj[2], obj[3]]], "shape_type": "rectangle"}]
    if sub is not None:
        shapes.append({"label": "subject", "points": [[sub[2], sub[3]], [sub[0], sub[1]]], "shape_type": "rectangle"})
    box_path = folder / f"{stem}.json"
    box_path.write_text(json.dumps({"shapes": shapes, "imageWidth": size[0], "imageHeight": size[1]}))
    return image_path, box_path


def interior(pixels: np.ndarray, box: torch.Tensor, margin: float = 3.0) -> np.ndarray:
    x1, y1, x2, y2 = box.tolist()
    return pixels[int(np.ceil(y1 + margin)) : int(np.floor(y2 - margin)), int(np.ceil(x1 + margin)) : int(np.floor(x2 - margin))]


@needs_samples
def test_augmentation_keeps_both_boxes_and_their_content(tmp_path):
    root = tmp_path / "Data"
    files = {"Img_Train": [], "Box_Train": [], "Point_Train": []}
    folder = root / "Seen" / "Img" / "Train" / "Bag" / "lift"
    folder.mkdir(parents=True)
    image_path, box_path = coloured_sample(folder, "Img_Train_Bag_lift_1")
    files["Img_Train"].append(image_path)
    files["Box_Train"].append(box_path)
    files["Point_Train"].append(place(root, "Seen", "Point", "Train", "Point_Train_Bag_1.txt", SAMPLES / "Point_Test_Bag_1.txt"))
    write_lists(root, files)
    data = PiadDataset(root, "Seen", "train", val_fraction=0.0, pairs_per_image=1)
    seen_boxes = set()
    for epoch in range(12):
        data.set_epoch(epoch)
        item = data[0]
        obj, sub = item["obj_box"], item["sub_box"]
        for box in (obj, sub):
            assert 0 <= box[0] < box[2] <= 224 and 0 <= box[1] < box[3] <= 224
        pixels = unnormalise(item["img"])
        red = interior(pixels, obj)
        blue = interior(pixels, sub)
        assert red.size and blue.size
        assert np.abs(red - [255, 0, 0]).max(axis=-1).mean() < 20
        assert np.abs(blue - [0, 0, 255]).max(axis=-1).mean() < 20
        # The box edges are tight: just outside the object box it is no longer red.
        x1, y1, x2, y2 = obj.tolist()
        outside = pixels[int((y1 + y2) / 2), min(int(np.ceil(x2 + 3)), 223)]
        if x2 + 3 < 224:
            assert outside[1] > 150  # white background, not red
        # The crop's proportions: the object box is 90x90 in the photo, so its squashed shape gives them.
        width, height = float(obj[2] - obj[0]), float(obj[3] - obj[1])
        assert float(item["image_aspect"]) == pytest.approx(height / width, rel=1e-5)
        seen_boxes.add(tuple(np.round(obj.numpy(), 2)))
    assert len(seen_boxes) > 6  # the crop really varies


@needs_samples
def test_missing_subject_gives_zero_box_and_crop_around_the_object(tmp_path):
    root = tmp_path / "Data"
    folder = root / "Seen" / "Img" / "Train" / "Bag" / "lift"
    folder.mkdir(parents=True)
    image_path, box_path = coloured_sample(folder, "Img_Train_Bag_lift_1", sub=None)
    cloud = place(root, "Seen", "Point", "Train", "Point_Train_Bag_1.txt", SAMPLES / "Point_Test_Bag_1.txt")
    write_lists(root, {"Img_Train": [image_path], "Box_Train": [box_path], "Point_Train": [cloud]})
    data = PiadDataset(root, "Seen", "train", val_fraction=0.0, pairs_per_image=1)
    lefts = set()
    for epoch in range(8):
        data.set_epoch(epoch)
        item = data[0]
        assert torch.equal(item["sub_box"], torch.zeros(4))
        red = interior(unnormalise(item["img"]), item["obj_box"])
        assert red.size and np.abs(red - [255, 0, 0]).max(axis=-1).mean() < 20
        lefts.add(round(float(item["obj_box"][0]), 3))
    assert len(lefts) > 1 and min(lefts) > 0


@needs_samples
def test_a_photo_stored_sideways_is_read_as_labelme_shows_it(tmp_path):
    """A JPEG stored turned (EXIF orientation 6, as phones save them) with LabelMe boxes drawn on the upright
    photo, as LabelMe shows it: the item's boxes fit, its aspect is the upright photo's."""
    root = tmp_path / "Data"
    folder = root / "Seen" / "Img" / "Test" / "Bag" / "lift"
    folder.mkdir(parents=True)
    image_path, box_path = coloured_sample(folder, "Img_Test_Bag_lift_1")  # upright 320x200, red object, blue subject
    upright = np.asarray(Image.open(image_path).convert("RGB"))
    exif = Image.Exif()
    exif[0x0112] = 6  # the stored pixels turn 90 degrees clockwise for display
    Image.fromarray(np.ascontiguousarray(np.rot90(upright, 1))).save(image_path, quality=98, exif=exif)
    with Image.open(image_path) as stored:
        assert stored.size == (200, 320)
    cloud = place(root, "Seen", "Point", "Test", "Point_Test_Bag_1.txt", SAMPLES / "Point_Test_Bag_1.txt")
    write_lists(root, {"Img_Test": [image_path], "Box_Test": [box_path], "Point_Test": [cloud]})
    item = PiadDataset(root, "Seen", "test")[0]
    pixels = unnormalise(item["img"])
    assert np.abs(interior(pixels, item["obj_box"]) - [255, 0, 0]).max(axis=-1).mean() < 20
    assert np.abs(interior(pixels, item["sub_box"]) - [0, 0, 255]).max(axis=-1).mean() < 20
    assert float(item["image_aspect"]) == pytest.approx(320 / 200)


def test_random_crop_bounds_contain_union_and_reach_borders():
    image = Image.new("RGB", (100, 80))
    boxes = BoxPair(object=(40.5, 30.2, 60.0, 50.7), subject=None, image_size=(100, 80))
    rng = np.random.default_rng(0)
    lefts, rights = set(), set()
    for _ in range(400):
        crop, shifted = random_crop_keeping_boxes(image, boxes, rng)
        assert shifted.subject is None
        w, h = crop.size
        x1, y1, x2, y2 = shifted.object
        assert 0 <= x1 and 0 <= y1 and x2 <= w and y2 <= h
        assert x2 - x1 == pytest.approx(60.0 - 40.5) and y2 - y1 == pytest.approx(50.7 - 30.2)
        lefts.add(40.5 - x1)
        rights.add(40.5 - x1 + w)
    assert min(lefts) == 0 and max(lefts) == 40  # uniform over [0, floor(x1)]
    assert min(rights) == 60 and max(rights) == 100  # uniform over [ceil(x2), width]


def test_mirror_moves_the_boxes_with_their_content():
    image = Image.new("RGB", (100, 80), (255, 255, 255))
    ImageDraw.Draw(image).rectangle([10, 20, 29, 39], fill=(255, 0, 0))  # object: x 10..30
    ImageDraw.Draw(image).rectangle([60, 5, 89, 74], fill=(0, 0, 255))  # subject: x 60..90
    boxes = BoxPair(object=(10.0, 20.0, 30.0, 40.0), subject=(60.0, 5.0, 90.0, 75.0), image_size=(100, 80))
    mirrored, moved = mirror_with_boxes(image, boxes)
    assert moved.object == (70.0, 20.0, 90.0, 40.0) and moved.subject == (10.0, 5.0, 40.0, 75.0)
    pixels = np.asarray(mirrored)
    assert (pixels[20:40, 70:90] == [255, 0, 0]).all() and (pixels[5:75, 10:40] == [0, 0, 255]).all()
    again, back = mirror_with_boxes(mirrored, moved)
    assert back == boxes and np.array_equal(np.asarray(again), np.asarray(image))
    _, none = mirror_with_boxes(image, BoxPair(object=boxes.object, subject=None, image_size=(100, 80)))
    assert none.subject is None


def test_zoom_out_places_the_image_and_its_boxes_on_a_larger_canvas():
    image = Image.new("RGB", (100, 80), (255, 255, 255))
    ImageDraw.Draw(image).rectangle([10, 20, 29, 39], fill=(255, 0, 0))
    boxes = BoxPair(object=(10.0, 20.0, 30.0, 40.0), subject=None, image_size=(100, 80))
    rng = np.random.default_rng(0)
    sizes = set()
    for _ in range(50):
        canvas, moved = zoom_out_with_boxes(image, boxes, rng)
        w, h = canvas.size
        assert 100 <= w <= 100 * ZOOM_OUT_MAX + 1 and 80 <= h <= 80 * ZOOM_OUT_MAX + 1 and moved.image_size == (w, h)
        x1, y1, x2, y2 = moved.object
        assert (x2 - x1, y2 - y1) == (20.0, 20.0) and 0 <= x1 and x2 <= w and 0 <= y1 and y2 <= h and moved.subject is None
        left, top = int(x1 - 10), int(y1 - 20)
        pixels = np.asarray(canvas)
        assert (pixels[int(y1):int(y2), int(x1):int(x2)] == [255, 0, 0]).all()  # the box's content came along
        assert np.array_equal(pixels[top:top + 80, left:left + 100], np.asarray(image))  # the image itself, unscaled
        sizes.add(w)
    assert len(sizes) > 10


@needs_samples
def test_flip_mirrors_training_images_and_boxes(tmp_path):
    root = tmp_path / "Data"
    folder = root / "Seen" / "Img" / "Train" / "Bag" / "lift"
    folder.mkdir(parents=True)
    image_path, box_path = coloured_sample(folder, "Img_Train_Bag_lift_1")
    cloud = place(root, "Seen", "Point", "Train", "Point_Train_Bag_1.txt", SAMPLES / "Point_Test_Bag_1.txt")
    write_lists(root, {"Img_Train": [image_path], "Box_Train": [box_path], "Point_Train": [cloud]})
    plain = PiadDataset(root, "Seen", "train", val_fraction=0.0, pairs_per_image=1, augment=False)[0]
    flipped = PiadDataset(root, "Seen", "train", val_fraction=0.0, pairs_per_image=1, augment=False, flip=1.0)[0]
    assert torch.allclose(flipped["img"], plain["img"].flip(-1), atol=1e-6)
    for key in ("obj_box", "sub_box"):
        x1, y1, x2, y2 = plain[key].tolist()
        assert flipped[key].tolist() == pytest.approx([224 - x2, y1, 224 - x1, y2], abs=1e-4)
    assert torch.equal(flipped["points"], plain["points"])
    with pytest.raises(InputError, match="flip"):
        PiadDataset(root, "Seen", "train", val_fraction=0.0, flip=1.5)
    with pytest.raises(InputError, match="zoom_out"):
        PiadDataset(root, "Seen", "train", val_fraction=0.0, zoom_out=-0.1)
    zoomed = PiadDataset(root, "Seen", "train", val_fraction=0.0, pairs_per_image=1, augment=False, zoom_out=1.0)[0]
    for key in ("obj_box", "sub_box"):  # smaller in the 224 frame
        x1, y1, x2, y2 = zoomed[key].tolist()
        p1, q1, p2, q2 = plain[key].tolist()
        assert x2 - x1 <= p2 - p1 + 1e-4 and y2 - y1 <= q2 - q1 + 1e-4


# ------------------------------------------------------------------ bad input


def corrupt_tree(root: Path, files: dict[str, list[Path]], problem: str) -> str:
    """Break the first test pair in one way; return a pattern the error must match."""
    seen = root / "Seen"
    if problem == "missing file":
        lines = (seen / "Point_Test.txt").read_text().splitlines()
        lines[0] = "Seen/Point/Test/Bag/Point_Test_Bag_99.txt"
        (seen / "Point_Test.txt").write_text("\n".join(lines))
        return r"Point_Test.txt, line 1: 'Seen/Point/Test/Bag/Point_Test_Bag_99.txt': no such file"
    if problem == "wrong token count":
        path = files["Point_Test"][0]
        lines = path.read_text().splitlines()
        lines[9] = " ".join(lines[9].split()[:-1])
        path.write_text("\n".join(lines))
        return r"Point_Test_Bag_1.txt, line 10: expected 22 .*tokens.*got 21.*Point_Test.txt, line 1"
    if problem == "unknown affordance":
        old = files["Img_Test"][0]
        new = old.with_name("Img_Test_Bag_fly_1.jpg")
        old.rename(new)
        box = files["Box_Test"][0]
        box.rename(box.with_name("Img_Test_Bag_fly_1.json"))
        lines = [ln.replace("Img_Test_Bag_lift_1", "Img_Test_Bag_fly_1") for ln in (seen / "Img_Test.txt").read_text().splitlines()]
        (seen / "Img_Test.txt").write_text("\n".join(lines))
        lines = [ln.replace("Img_Test_Bag_lift_1", "Img_Test_Bag_fly_1") for ln in (seen / "Box_Test.txt").read_text().splitlines()]
        (seen / "Box_Test.txt").write_text("\n".join(lines))
        return r"Img_Test_Bag_fly_1.jpg: unknown affordance 'fly'.*Img_Test.txt, line 1"
    if problem == "undecodable image":
        path = files["Img_Test"][0]
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])  # cut inside the compressed scan
        return r"Img_Test_Bag_lift_1.jpg: .*(truncated|corrupt|not an image).*Img_Test.txt, line 1"
    if problem == "box outside its image":
        path = files["Box_Test"][0]
        doc = json.loads(path.read_text())
        for shape in doc["shapes"]:
            if shape["label"] == "object":
                shape["points"][1] = [900.0, 455.0]
        path.write_text(json.dumps(doc))
        return r"Img_Test_Bag_lift_1.json: boxes of Img_Test_Bag_lift_1.jpg: object box.*outside the 408x612 image.*Box_Test.txt, line 1"
    if problem == "class mismatch":
        lines = (seen / "Point_Test.txt").read_text().splitlines()
        lines[0] = lines[1]  # a Chair cloud on the Bag image's line
        (seen / "Point_Test.txt").write_text("\n".join(lines))
        return r"Point_Test_Chair_1.txt: a Chair cloud paired with Bag image Img_Test_Bag_lift_1.jpg.*Point_Test.txt, line 1"
    if problem == "box of another image":
        lines = (seen / "Box_Test.txt").read_text().splitlines()
        lines[0] = lines[1]
        (seen / "Box_Test.txt").write_text("\n".join(lines))
        return r"Img_Test_Chair_sit_1.json: box file does not belong to image Img_Test_Bag_lift_1.jpg"
    raise AssertionError(problem)


BAD_INPUTS = [
    "missing file",
    "wrong token count",
    "unknown affordance",
    "undecodable image",
    "box outside its image",
    "class mismatch",
    "box of another image",
]


@needs_samples
@pytest.mark.parametrize("problem", BAD_INPUTS)
def test_bad_input_raises_naming_file_and_line(tree, problem):
    root, files = tree
    pattern = corrupt_tree(root, files, problem)
    with pytest.raises(DatasetError, match=pattern):
        PiadDataset(root, "Seen", "test")


@needs_samples
@pytest.mark.parametrize("problem", BAD_INPUTS)
def test_bad_input_skipped_with_a_warning(tree, problem, caplog):
    root, files = tree
    pattern = corrupt_tree(root, files, problem)
    with caplog.at_level(logging.WARNING, logger="iag.data"):
        data = PiadDataset(root, "Seen", "test", skip_bad=True)
    assert data.skipped == 1 and len(data) == 1
    assert data[0]["object_class"] == "Chair"
    assert any(__import__("re").search(pattern, m) for m in data.problems)
    messages = [r.getMessage() for r in caplog.records]
    assert any("skipping bad sample" in m for m in messages)
    assert any("skipped 1 bad sample" in m for m in messages)


@needs_samples
@pytest.mark.parametrize("skip_bad", [False, True])
def test_lists_of_different_lengths_always_raise(tree, skip_bad):
    root, _ = tree
    lines = (root / "Seen" / "Point_Test.txt").read_text().splitlines()
    (root / "Seen" / "Point_Test.txt").write_text("\n".join(lines[:1]))
    with pytest.raises(DatasetError, match=r"test lists differ in length \(Img_Test: 2, Box_Test: 2, Point_Test: 1 lines\)"):
        PiadDataset(root, "Seen", "test", skip_bad=skip_bad)


@needs_samples
def test_train_image_and_box_lists_of_different_lengths_raise(tree):
    root, _ = tree
    lines = (root / "Seen" / "Box_Train.txt").read_text().splitlines()
    (root / "Seen" / "Box_Train.txt").write_text("\n".join(lines[:-1]))
    with pytest.raises(DatasetError, match=r"Img_Train and Box_Train differ in length \(6 and 5 lines\)"):
        PiadDataset(root, "Seen", "train", skip_bad=True)


@needs_samples
def test_bad_training_cloud_and_unpairable_image(tree):
    root, files = tree
    # Break both Chair training clouds: the Chair images then have nothing to pair with.
    for path in files["Point_Train"][2:]:
        path.write_text("not a point file\n")
    with pytest.raises(DatasetError, match=r"Point_Train_Chair_1.txt, line 1: expected 22"):
        PiadDataset(root, "Seen", "train", val_fraction=0.0)
    data = PiadDataset(root, "Seen", "train", val_fraction=0.0, skip_bad=True)
    assert len(data) == 3 and data.skipped == 2 + 3
    assert sum("no training point cloud of class Chair" in m for m in data.problems) == 3
    for path in files["Point_Train"][:2]:
        path.write_text("not a point file\n")
    with pytest.raises(DatasetError, match=r"no usable train samples \(10 bad sample\(s\) skipped\)"):
        PiadDataset(root, "Seen", "train", val_fraction=0.0, skip_bad=True)


