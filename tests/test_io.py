"""Readers and preprocessing of iag.data.io, against the real PIAD samples and independent computations."""

from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image
from torchvision import transforms

from iag.constants import AFFORDANCES, IMAGENET_MEAN, IMAGENET_STD
from iag.errors import FileFormatError, InputError
from iag.data.io import (
    BoxPair,
    boxes_to_network,
    check_box,
    check_boxes,
    image_to_tensor,
    load_image,
    normalize_cloud,
    parse_box_string,
    read_cloud,
    read_cloud_with_labels,
    read_labelme_boxes,
    read_piad_points,
    resample_cloud,
    spread_to_points,
    spread_weights,
)

from conftest import SAMPLES
needs_samples = pytest.mark.skipif(not SAMPLES.is_dir(), reason=f"PIAD samples not found at {SAMPLES}")

PIAD_LINE = "abc123 Bag 0.1 0.2 0.3 " + " ".join(["0.0"] * 17)


def piad_text(lines: int = 5) -> str:
    rng = np.random.default_rng(lines)
    rows = []
    for xyz in rng.normal(size=(lines, 3)):
        labels = rng.uniform(0, 1, 17)
        rows.append("abc123 Bag " + " ".join(f"{v:.6f}" for v in (*xyz, *labels)))
    return "\n".join(rows) + "\n"


def independent_piad(path: Path) -> tuple[np.ndarray, np.ndarray, set[str], set[str]]:
    points, labels, ids, classes = [], [], set(), set()
    for line in path.read_text().splitlines():
        tokens = line.split(" ")
        tokens = [t for t in tokens if t != ""]
        ids.add(tokens[0])
        classes.add(tokens[1])
        points.append([float(t) for t in tokens[2:5]])
        labels.append([float(t) for t in tokens[5:]])
    return np.array(points), np.array(labels), ids, classes


# ----------------------------------------------------------------- PIAD files


@needs_samples
@pytest.mark.parametrize(
    ("stem", "cls", "nonzero"),
    [("Point_Test_Bag_1", "Bag", {"grasp", "contain", "lift", "open"}), ("Point_Test_Chair_1", "Chair", {"sit", "support", "move"})],
)
def test_piad_samples_match_an_independent_parse(stem, cls, nonzero):
    path = SAMPLES / f"{stem}.txt"
    cloud = read_piad_points(path)
    points, labels, ids, classes = independent_piad(path)
    assert cloud.points.shape == (2048, 3) and cloud.points.dtype == np.float32
    assert cloud.labels.shape == (2048, 17) and cloud.labels.dtype == np.float32
    np.testing.assert_array_equal(cloud.points, points.astype(np.float32))
    np.testing.assert_array_equal(cloud.labels, labels.astype(np.float32))
    assert classes == {cls} and cloud.object_class == cls
    assert ids == {cloud.shape_id}
    assert {AFFORDANCES[k] for k in np.flatnonzero(cloud.labels.any(axis=0))} == nonzero


@needs_samples
def test_read_cloud_keeps_piad_labels_and_accepts_uploads():
    path = SAMPLES / "Point_Test_Bag_1.txt"
    direct = read_piad_points(path)
    loaded = read_cloud_with_labels(path)
    np.testing.assert_array_equal(loaded.points, direct.points)
    np.testing.assert_array_equal(loaded.labels, direct.labels)
    assert loaded.object_class == "Bag"
    uploaded = read_cloud((path.read_bytes(), "my bag.txt"))
    np.testing.assert_array_equal(uploaded, direct.points)


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        (PIAD_LINE + "\n" + PIAD_LINE.rsplit(" ", 1)[0] + "\n", 2, "22"),  # 21 tokens on line 2
        (PIAD_LINE + "\n" + PIAD_LINE + " 0.5\n", 2, "got 23"),
        (PIAD_LINE.replace("0.2", "zero.two") + "\n", 1, "'zero.two' is not a number"),
        (PIAD_LINE + "\n\n" + PIAD_LINE.replace("0.3", "nan") + "\n", 3, "NaN or infinite"),
        (PIAD_LINE.replace("0.1", "inf") + "\n", 1, "NaN or infinite"),
        (PIAD_LINE.replace("Bag", "Spaceship") + "\n", 1, "unknown object class 'Spaceship'"),
        (PIAD_LINE + "\n" + PIAD_LINE.replace("Bag", "Mug") + "\n", 2, "class 'Mug' differs"),
        (PIAD_LINE + "\n" + PIAD_LINE.replace("abc123", "zzz") + "\n", 2, "shape 'zzz' differs"),
        (PIAD_LINE.rsplit(" ", 1)[0] + " 1.5\n", 1, "'stab' is 1.5"),
    ],
)
def test_bad_piad_files_name_file_and_line(tmp_path, text, line, words):
    path = tmp_path / "Point_Bad.txt"
    path.write_text(text)
    with pytest.raises(FileFormatError) as info:
        read_piad_points(path)
    assert info.value.path == str(path)
    assert info.value.line == line
    assert words in str(info.value)
    assert f"{path}, line {line}:" in str(info.value)


def test_empty_and_missing_piad_files(tmp_path):
    empty = tmp_path / "empty.txt"
    empty.write_text("\n  \n")
    with pytest.raises(FileFormatError, match="empty"):
        read_piad_points(empty)
    with pytest.raises(FileFormatError, match="no such file") as info:
        read_piad_points(tmp_path / "absent.txt")
    assert "absent.txt" in str(info.value)


def test_piad_blank_lines_are_skipped_with_line_numbers_kept(tmp_path):
    text = piad_text(4)
    path = tmp_path / "p.txt"
    path.write_text("\n" + text.replace("\n", "\n\n", 1))
    cloud = read_piad_points(path)
    assert cloud.points.shape == (4, 3)


# ---------------------------------------------------------------------- boxes


@needs_samples
@pytest.mark.parametrize("stem", ["Img_Test_Bag_lift_1", "Img_Test_Chair_sit_1"])
def test_labelme_samples_match_the_json(stem):
    path = SAMPLES / f"{stem}.json"
    doc = json.loads(path.read_text())
    expected = {}
    for shape in doc["shapes"]:
        (ax, ay), (bx, by) = shape["points"]
        expected[shape["label"]] = (min(ax, bx), min(ay, by), max(ax, bx), max(ay, by))
    boxes = read_labelme_boxes(path)
    assert boxes.object == pytest.approx(expected["object"], abs=0)
    assert boxes.subject == pytest.approx(expected["subject"], abs=0)
    assert boxes.image_size == (doc["imageWidth"], doc["imageHeight"])
    # The sample images are the ones the boxes were drawn on.
    assert load_image(SAMPLES / f"{stem}.jpg").size == boxes.image_size


def labelme(shapes, **extra) -> str:
    return json.dumps({"shapes": shapes, "imageData": "AAAA", **extra})


def test_labelme_corner_order_and_missing_subject(tmp_path):
    path = tmp_path / "b.json"
    path.write_text(labelme([{"label": "object", "points": [[30, 40], [10, 5]], "shape_type": "rectangle"}]))
    boxes = read_labelme_boxes(path)
    assert boxes == BoxPair(object=(10.0, 5.0, 30.0, 40.0), subject=None, image_size=None)


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ("{not json", "not valid JSON"),
        (labelme([{"label": "subject", "points": [[0, 0], [5, 5]]}]), "no rectangle labelled 'object'"),
        (labelme([{"label": "object", "points": [[0, 0], [5, 5], [6, 6]]}]), "expected 2 corner points"),
        (labelme([{"label": "object", "points": [[0, 0]]}]), "expected 2 corner points"),
        (labelme([{"label": "object", "points": [[0, "a"], [5, 5]]}]), "pairs of numbers"),
        (labelme([{"label": "object", "points": [[0, 0], [5, 5]], "shape_type": "polygon"}]), "'rectangle'"),
        (labelme([{"label": "object", "points": [[0, 0], [5, 5]]}] * 2), "second 'object'"),
        (json.dumps({"version": "5"}), "'shapes'"),
    ],
)
def test_bad_labelme_files(tmp_path, content, words):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(FileFormatError) as info:
        read_labelme_boxes(path)
    assert str(path) in str(info.value) and words in str(info.value)


def test_parse_box_string():
    assert parse_box_string("1,2,30,40") == BoxPair((1.0, 2.0, 30.0, 40.0), None)
    pair = parse_box_string(" 1, 2, 30, 40 ; 0.5,1.5,100,200 ")
    assert pair.object == (1.0, 2.0, 30.0, 40.0) and pair.subject == (0.5, 1.5, 100.0, 200.0)


@pytest.mark.parametrize("text", ["1,2,3", "1,2,3,4,5", "a,2,3,4", "1,2,3,4;1,2,3,4;1,2,3,4", "1,2,nan,4", ""])
def test_bad_box_strings(text):
    with pytest.raises(InputError, match="box string"):
        parse_box_string(text)


@pytest.mark.parametrize(
    ("box", "words"),
    [
        ((10, 10, 10, 50), "degenerate"),  # zero width
        ((10, 10, 50, 10), "degenerate"),  # zero height
        ((50, 10, 10, 50), "degenerate"),  # x2 < x1
        ((10, 50, 50, 10), "degenerate"),  # y2 < y1
        ((10, 10, 150, 50), "outside the 100x80 image"),
        ((-30, 10, 50, 50), "outside"),
        ((200, 200, 300, 300), "outside"),
        ((-4, 10, -1, 50), "outside"),  # within the tolerance, but nothing left once clipped
        ((1, 2, float("inf"), 4), "NaN or infinite"),
    ],
)
def test_bad_boxes_name_the_box(box, words):
    with pytest.raises(InputError) as info:
        check_box(box, (100, 80), "object box")
    assert str(info.value).startswith("object box:") and words in str(info.value)


def test_boxes_a_little_outside_are_clipped():
    assert check_box((-3.0, -2.0, 104.0, 81.5), (100, 80), "b") == (0.0, 0.0, 100.0, 80.0)
    assert check_box((10.0, 20.0, 30.0, 40.0), (100, 80), "b") == (10.0, 20.0, 30.0, 40.0)


def test_check_boxes_scales_to_a_resized_copy_and_refuses_another_aspect():
    pair = BoxPair((10.0, 20.0, 30.0, 40.0), (0.0, 0.0, 100.0, 200.0), image_size=(100, 200))
    fitted = check_boxes(pair, (50, 100))
    assert fitted.object == pytest.approx((5.0, 10.0, 15.0, 20.0))
    assert fitted.subject == pytest.approx((0.0, 0.0, 50.0, 100.0))
    assert fitted.image_size == (50, 100)
    with pytest.raises(InputError, match="100x200"):
        check_boxes(pair, (100, 100))
    with pytest.raises(InputError, match="subject box"):
        check_boxes(BoxPair((1, 1, 5, 5), (5, 5, 1, 1)), (100, 100))


def test_boxes_to_network_scales_each_axis():
    sub, obj = boxes_to_network(BoxPair((0.0, 0.0, 408.0, 612.0), None), (408, 612))
    assert sub.dtype == torch.float32 and torch.equal(sub, torch.zeros(4))
    assert obj.tolist() == pytest.approx([0.0, 0.0, 224.0, 224.0])
    sub, obj = boxes_to_network(BoxPair((102.0, 153.0, 204.0, 306.0), (0.0, 306.0, 408.0, 612.0)), (408, 612))
    assert obj.tolist() == pytest.approx([56.0, 56.0, 112.0, 112.0])
    assert sub.tolist() == pytest.approx([0.0, 112.0, 224.0, 224.0])


# --------------------------------------------------------------------- images


def image_bytes(fmt: str, size=(64, 48)) -> bytes:
    rng = np.random.default_rng(1)
    image = Image.fromarray(rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))
    buffer = io.BytesIO()
    image.save(buffer, format=fmt, **({"lossless": True} if fmt == "WEBP" else {}))
    return buffer.getvalue()


@pytest.mark.parametrize("fmt", ["PNG", "JPEG", "WEBP"])
def test_load_image_formats_from_path_and_bytes(tmp_path, fmt):
    data = image_bytes(fmt)
    path = tmp_path / f"img.{fmt.lower()}"
    path.write_bytes(data)
    from_path = load_image(path)
    from_bytes = load_image(data)
    assert from_path.mode == "RGB" and from_path.size == (64, 48)
    assert np.array_equal(np.asarray(from_path), np.asarray(from_bytes))
    if fmt != "JPEG":  # lossless
        assert np.array_equal(np.asarray(from_path), np.asarray(Image.open(io.BytesIO(data)).convert("RGB")))


def oriented_bytes(fmt: str, orientation: int, size=(64, 48)) -> tuple[bytes, np.ndarray]:
    """An image stored ``size`` with EXIF ``orientation``, and its stored pixels."""
    pixels = np.random.default_rng(2).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
    exif = Image.Exif()
    exif[0x0112] = orientation
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format=fmt, exif=exif, **({"quality": 100} if fmt == "JPEG" else {}))
    return buffer.getvalue(), pixels


# EXIF orientation -> how the stored pixels turn for display, written with numpy (rot90 turns anticlockwise).
UPRIGHT = {
    1: lambda a: a, 2: lambda a: a[:, ::-1], 3: lambda a: np.rot90(a, 2), 4: lambda a: a[::-1],
    5: lambda a: np.rot90(a, 1)[::-1], 6: lambda a: np.rot90(a, -1), 7: lambda a: np.rot90(a, -1)[::-1],
    8: lambda a: np.rot90(a, 1),
}


@pytest.mark.parametrize("orientation", sorted(UPRIGHT))
def test_images_come_upright_as_their_exif_orientation_says(orientation):
    """A phone photo stored sideways comes as it is seen (as LabelMe and browsers show it, so boxes drawn on it fit)."""
    data, stored = oriented_bytes("PNG", orientation)
    image = load_image((data, "phone.png"))
    np.testing.assert_array_equal(np.asarray(image), UPRIGHT[orientation](stored))
    assert image.size == ((48, 64) if orientation >= 5 else (64, 48))
    jpeg, _ = oriented_bytes("JPEG", orientation)
    assert load_image((jpeg, "phone.jpg")).size == image.size


def test_a_damaged_exif_block_leaves_the_stored_pixels(monkeypatch):
    data, stored = oriented_bytes("PNG", 6)
    monkeypatch.setattr(Image.Image, "getexif", lambda self: (_ for _ in ()).throw(SyntaxError("bad EXIF")))
    np.testing.assert_array_equal(np.asarray(load_image((data, "odd.png"))), stored)


def test_a_jpeg_over_the_pixel_cap_can_be_decoded_smaller():
    """shrink_jpeg: JPEG's reduced decoding at the least of 1/2, 1/4, 1/8 that fits the cap, the same picture at
    that size (against a box-filter reduction of the full decode); other formats, or too large even at 1/8, are
    refused."""
    y, x = np.mgrid[0:96, 0:160]
    smooth = np.stack([x * 255 // 159, y * 255 // 95, (x + y) * 255 // 254], axis=-1).astype(np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(smooth).save(buffer, format="JPEG", quality=95)
    data = buffer.getvalue()
    with pytest.raises(FileFormatError, match="15,360 pixels, more than the 4,000 accepted"):
        load_image((data, "photo.jpg"), max_pixels=4_000)
    for cap, size in ((4_000, (80, 48)), (3_000, (40, 24)), (300, (20, 12))):
        small = load_image((data, "photo.jpg"), max_pixels=cap, shrink_jpeg=True)
        assert small.size == size
        reduced = np.asarray(Image.open(io.BytesIO(data)).convert("RGB").reduce(160 // size[0])).astype(int)
        assert np.abs(np.asarray(small).astype(int) - reduced).mean() < 4
    with pytest.raises(FileFormatError, match="more than the 200 accepted"):
        load_image((data, "photo.jpg"), max_pixels=200, shrink_jpeg=True)  # 1/8 is 240 pixels
    png, _ = oriented_bytes("PNG", 1, size=(160, 96))
    with pytest.raises(FileFormatError, match="more than the 4,000 accepted"):
        load_image((png, "photo.png"), max_pixels=4_000, shrink_jpeg=True)


def test_not_an_image_and_truncated_images_name_the_file(tmp_path):
    text = tmp_path / "notes.jpg"
    text.write_text("hello, not a picture")
    with pytest.raises(FileFormatError, match="not an image") as info:
        load_image(text)
    assert str(text) in str(info.value)
    truncated = tmp_path / "cut.jpg"
    truncated.write_bytes(image_bytes("JPEG", (256, 256))[:1500])
    with pytest.raises(FileFormatError, match="truncated") as info:
        load_image(truncated)
    assert str(truncated) in str(info.value)
    with pytest.raises(FileFormatError, match="upload.png"):
        load_image((b"\x89PNG\r\n\x1a\n garbage", "upload.png"))


def png_header_claiming(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width x height`` but whose data is one tiny row."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = lambda kind, body: struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))  # noqa: E731
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 4)) + chunk(b"IEND", b"")


def test_image_caps_are_checked_before_decoding(tmp_path):
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(png_header_claiming(6_000, 6_000))
    with pytest.raises(FileFormatError, match="pixels") as info:
        load_image(bomb)
    assert str(bomb) in str(info.value)
    huge = tmp_path / "huge.png"
    huge.write_bytes(png_header_claiming(100_000, 100_000))  # past PIL's own bomb limit
    with pytest.raises(FileFormatError, match="pixels"):
        load_image(huge)
    small = tmp_path / "small.png"
    small.write_bytes(image_bytes("PNG", (100, 100)))
    with pytest.raises(FileFormatError, match="10,000 pixels"):
        load_image(small, max_pixels=5_000)
    with pytest.raises(FileFormatError, match="bytes"):
        load_image(small, max_bytes=100)
    assert load_image(small, max_pixels=10_000).size == (100, 100)


def test_image_to_tensor_equals_torchvision_pipeline():
    image = Image.open(io.BytesIO(image_bytes("PNG", (300, 170)))).convert("RGB")
    pipeline = transforms.Compose(
        [transforms.Resize((224, 224), interpolation=transforms.InterpolationMode.BICUBIC), transforms.ToTensor(), transforms.Normalize(IMAGENET_MEAN, IMAGENET_STD)]
    )
    ours = image_to_tensor(image)
    assert ours.shape == (3, 224, 224) and ours.dtype == torch.float32
    torch.testing.assert_close(ours, pipeline(image), rtol=0, atol=1e-6)


# --------------------------------------------------------------------- clouds


def known_cloud(n: int = 300) -> np.ndarray:
    return np.random.default_rng(7).normal(size=(n, 3)).astype(np.float32)


def test_columns_npy_npz_round_trip(tmp_path):
    cloud = known_cloud()
    xyz = tmp_path / "c.xyz"
    xyz.write_text("# a comment\n" + "\n".join(" ".join(repr(float(v)) for v in p) for p in cloud) + "\n")
    np.testing.assert_array_equal(read_cloud(xyz), cloud)
    txt = tmp_path / "c.txt"
    np.savetxt(txt, np.hstack([cloud, np.ones((len(cloud), 3), np.float32)]), fmt="%.9g", delimiter=",")
    np.testing.assert_array_equal(read_cloud(txt), cloud)
    for name, array in [("n3", cloud), ("3n", cloud.T.copy()), ("n6", np.hstack([cloud, cloud])), ("1n3", cloud[None])]:
        path = tmp_path / f"{name}.npy"
        np.save(path, array.astype(np.float64))
        np.testing.assert_array_equal(read_cloud(path), cloud, err_msg=name)
    np.savez(tmp_path / "k.npz", points=cloud, heatmap=np.zeros(len(cloud)))
    np.testing.assert_array_equal(read_cloud(tmp_path / "k.npz"), cloud)
    np.savez(tmp_path / "one.npz", anything=cloud.T)
    np.testing.assert_array_equal(read_cloud(tmp_path / "one.npz"), cloud)


@pytest.mark.parametrize("fmt", ["ply", "obj"])
def test_trimesh_point_clouds_are_taken_as_they_are(tmp_path, fmt):
    cloud = known_cloud()
    path = tmp_path / f"c.{fmt}"
    trimesh.PointCloud(cloud).export(path)
    np.testing.assert_allclose(read_cloud(path), cloud, rtol=0, atol=1e-6)


@pytest.mark.parametrize("fmt", ["ply", "obj", "off", "stl", "glb"])
def test_meshes_are_sampled_on_their_surface_with_the_seed(tmp_path, fmt):
    mesh = trimesh.creation.box(extents=(2.0, 4.0, 6.0))
    path = tmp_path / f"m.{fmt}"
    mesh.export(path)
    points = read_cloud(path, mesh_samples=1000, seed=3)
    assert points.shape == (1000, 3)
    # On the box surface: inside the box, and on at least one face.
    half = np.array([1.0, 2.0, 3.0])
    assert (np.abs(points) <= half + 1e-5).all()
    assert (np.abs(np.abs(points) - half).min(axis=1) < 1e-5).all()
    # Area-weighted: the two 4x6 faces (x = +-1) hold 48 of the 88 units of area.
    on_x = (np.abs(np.abs(points[:, 0]) - 1.0) < 1e-5).mean()
    assert abs(on_x - 48 / 88) < 0.05
    np.testing.assert_array_equal(points, read_cloud(path, mesh_samples=1000, seed=3))
    assert not np.array_equal(points, read_cloud(path, mesh_samples=1000, seed=4))


def test_upload_name_only_picks_the_format(tmp_path):
    cloud = known_cloud()
    decoy = tmp_path / "decoy.npy"
    np.save(decoy, known_cloud(50))
    buffer = io.BytesIO()
    np.save(buffer, cloud)
    # The filename names an existing file; only its suffix may be used.
    got = read_cloud((buffer.getvalue(), str(decoy)))
    np.testing.assert_array_equal(got, cloud)
    with pytest.raises(FileFormatError, match="unknown cloud format"):
        read_cloud((buffer.getvalue(), "../../etc/passwd"))


def write(path: Path, data) -> Path:
    if isinstance(data, str):
        path.write_text(data)
    else:
        path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    ("name", "content", "words"),
    [
        ("two.xyz", "0 0 0\n1 1 1\n", "has 2 points, expected at least 3"),
        ("nan.xyz", "0 0 0\n1 nan 1\n2 2 2\n", "line 2: NaN or infinite"),
        ("cols.xyz", "0 0 0\n1 1\n2 2 2\n", "line 2: expected 3 columns"),
        ("word.xyz", "0 0 0\n1 x 1\n2 2 2\n", "line 2: 'x' is not a number"),
        ("narrow.txt", "0 0\n1 1\n2 2\n", "line 1: expected at least 3 numbers"),
        ("cloud.pcd", "whatever", "unknown cloud format '.pcd'"),
        ("junk.ply", b"this is not a ply file at all", "not a readable .ply"),
        ("big.ply", "ply\nformat ascii 1.0\nelement vertex 9000000\nproperty float x\nproperty float y\n"
         "property float z\nend_header\n", "9,000,000 vertices"),
        ("big.off", "OFF\n10 7000000 0\n", "7,000,000 faces"),
        ("junk.npy", b"\x93NUMPY nonsense", "not a readable .npy"),
    ],
)
def test_bad_cloud_files_name_the_file(tmp_path, name, content, words):
    path = write(tmp_path / name, content)
    with pytest.raises(FileFormatError) as info:
        read_cloud(path)
    assert str(path) in str(info.value) and words in str(info.value)


def test_bad_cloud_arrays(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros(30))
    np.save(tmp_path / "wide.npy", np.zeros((2, 2)))
    np.save(tmp_path / "text.npy", np.array([["a", "b", "c"]] * 4))
    np.save(tmp_path / "obj.npy", np.array([None, 1], dtype=object), allow_pickle=True)
    cloud = known_cloud(20)
    cloud[5, 1] = np.inf
    np.save(tmp_path / "inf.npy", cloud)
    np.savez(tmp_path / "two.npz", a=known_cloud(), b=known_cloud())
    expected = {
        "flat.npy": "shape [30]",
        "wide.npy": "shape [2, 2]",
        "text.npy": "expected numbers",
        "obj.npy": "not a readable .npy",
        "inf.npy": "point 5 has a NaN or infinite",
        "two.npz": "'points'",
    }
    for name, words in expected.items():
        with pytest.raises(FileFormatError) as info:
            read_cloud(tmp_path / name)
        assert str(tmp_path / name) in str(info.value) and words in str(info.value), name
    np.save(tmp_path / "many.npy", known_cloud(1000))
    with pytest.raises(FileFormatError, match="more than the 999"):
        read_cloud(tmp_path / "many.npy", max_points=999)


def test_mesh_of_zero_area_is_refused(tmp_path):
    flat = trimesh.Trimesh(vertices=[[0, 0, 0], [1, 0, 0], [2, 0, 0]], faces=[[0, 1, 2]], process=False)
    path = tmp_path / "line.ply"
    flat.export(path)
    with pytest.raises(FileFormatError, match="zero surface area"):
        read_cloud(path)


# -------------------------------------------------------------- preprocessing


def test_normalize_cloud():
    raw = known_cloud() * np.array([3.0, 1.0, 0.2], np.float32) + np.array([10.0, -4.0, 2.0], np.float32)
    normalised, centre, scale = normalize_cloud(raw)
    assert normalised.dtype == np.float32 and normalised.shape == raw.shape
    np.testing.assert_allclose(normalised.mean(axis=0), 0.0, atol=1e-6)
    assert np.linalg.norm(normalised, axis=1).max() == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose(centre, raw.astype(np.float64).mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(normalised * scale + centre, raw, atol=1e-5)
    with pytest.raises(InputError, match="coincide"):
        normalize_cloud(np.ones((10, 3)))
    with pytest.raises(InputError, match=r"\[N, 3\]"):
        normalize_cloud(np.ones((10, 2)))
    with pytest.raises(InputError, match="NaN"):
        normalize_cloud(np.array([[0, 0, 0], [1, 1, np.nan], [2, 2, 2]]))


def slow_fps(points: np.ndarray, n: int) -> list[int]:
    chosen = [0]
    dist = [float("inf")] * len(points)
    for _ in range(n - 1):
        last = points[chosen[-1]]
        for i, p in enumerate(points):
            d = float(((p - last) ** 2).sum())
            dist[i] = min(dist[i], d)
        best = max(range(len(points)), key=lambda i: (dist[i], -i))
        chosen.append(best)
    return chosen


def test_resample_down_is_farthest_point_sampling_from_index_0():
    points = known_cloud(400)
    sampled, index = resample_cloud(points, 64)
    assert sampled.shape == (64, 3) and index.dtype == np.int64
    assert index[0] == 0 and np.all(np.diff(index) > 0)  # kept in file order
    np.testing.assert_array_equal(sampled, points[index])
    assert set(index.tolist()) == set(slow_fps(points, 64))
    again, index2 = resample_cloud(points, 64)
    np.testing.assert_array_equal(index, index2)


def test_resample_up_repeats_cyclically_and_identity_at_n():
    points = known_cloud(300)
    sampled, index = resample_cloud(points, 2048)
    np.testing.assert_array_equal(index, np.arange(2048) % 300)
    np.testing.assert_array_equal(sampled, points[index])
    same, index = resample_cloud(points, 300)
    np.testing.assert_array_equal(index, np.arange(300))
    np.testing.assert_array_equal(same, points)


def slow_spread(values, sampled, points):
    out = []
    for p in points.astype(np.float64):
        d2 = ((sampled.astype(np.float64) - p) ** 2).sum(axis=1)
        order = np.argsort(d2, kind="stable")[:3]
        if d2[order[0]] == 0:
            out.append(values[order[0]])
            continue
        w = 1.0 / (d2[order] + 1e-8)
        out.append((values[order] * w).sum() / w.sum())
    return np.array(out)


@pytest.mark.parametrize(("count", "n"), [(700, 256), (100, 256)])
def test_spread_is_exact_on_sampled_points_and_matches_3nn_idw(count, n):
    points = known_cloud(count)
    sampled, index = resample_cloud(points, n)
    values = np.random.default_rng(0).uniform(size=n).astype(np.float32)
    if count < n:
        values = values[np.arange(n) % count]  # duplicates carry the same value, as the network gives them
    spread = spread_to_points(values, sampled, points)
    assert spread.shape == (count,) and spread.dtype == np.float32
    np.testing.assert_array_equal(spread[index], values)
    np.testing.assert_allclose(spread, slow_spread(values, sampled, points), rtol=0, atol=1e-5)
    constant = spread_to_points(np.full(n, 0.37, np.float32), sampled, points)
    np.testing.assert_allclose(constant, 0.37, rtol=0, atol=1e-6)


def test_spread_weights_are_reusable():
    points = known_cloud(900)
    sampled, _ = resample_cloud(points, 128)
    weights = spread_weights(sampled, points)
    assert weights.index.shape == (900, 3) and weights.weight.shape == (900, 3)
    np.testing.assert_allclose(weights.weight.sum(axis=1), 1.0, atol=1e-6)
    for seed in range(2):
        values = np.random.default_rng(seed).uniform(size=128).astype(np.float32)
        np.testing.assert_array_equal(
            spread_to_points(values, sampled, points, weights=weights), spread_to_points(values, sampled, points)
        )
    with pytest.raises(InputError, match="weights"):
        spread_to_points(np.zeros(128), sampled, points[:10], weights=weights)


def test_spread_to_points_off_the_samples():
    sampled = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5]], np.float32)
    values = np.array([0.0, 1.0, 1.0, 9.0], np.float32)
    fine = np.array([[0.5, 0.0, 0.0], [0.5, 0.5, 0.0]], np.float32)
    np.testing.assert_allclose(spread_to_points(values, sampled, fine), slow_spread(values, sampled, fine), atol=1e-6)
    # Midway between 0 and 1 along x the two nearest weigh equally; (0,1,0) is farther.
    d2 = np.array([0.25, 0.25, 1.25])
    w = 1 / (d2 + 1e-8)
    assert spread_to_points(values, sampled, fine)[0] == pytest.approx((w @ [0.0, 1.0, 1.0]) / w.sum(), abs=1e-6)
    with pytest.raises(InputError):
        spread_to_points(values[:3], sampled, fine)
