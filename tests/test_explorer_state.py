"""The explorer's logic without a browser: dataset index, boxes, grounding on changes, clients, uploads."""

from __future__ import annotations

import dataclasses
import io
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import iag
from iag.affordances import a_class
from iag.errors import DatasetError, FileFormatError, IagError, InputError
from iag.inference import UNSURE_OBJECT, Grounder
from iag.data.io import load_image, read_labelme_boxes, read_piad_points
from iag.evaluation.metrics import per_sample_metrics
from iag.network.model import IAG, IAGConfig

from explorer.catalog import ALL, DatasetCatalog
from explorer.colors import heat_colors, mask_colors
from explorer.figures import object_regions, region_of_pixel
from explorer.panels.grounding import affordance_table, photo_crop_view, summary_text
from explorer.context import ExplorerContext
from explorer.state import IMAGE_AFFORDANCE, ExplorerState, clamp_box
from explorer.uploads import MAX_UPLOAD_BYTES, read_cloud_upload, read_image_upload, safe_name

from conftest import SAMPLES
SMALL_CONFIG = IAGConfig(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125)


pytestmark = pytest.mark.usefixtures("app_threads")


# ------------------------------------------------------------------ builders (also used by the browser tests)


def build_tiny_tree(root: Path) -> Path:
    """A PIAD-format Seen tree from the four real samples: test lists, and a training split found by name.

    Test: Bag/lift and Chair/sit, each with its cloud on the same list line.
    Train: copies of the same files under training names, without lists.
    """
    if not SAMPLES.is_dir():
        pytest.skip(f"the PIAD samples are not here ({SAMPLES})")
    seen = root / "Seen"
    lists: dict[str, list[str]] = {"Img": [], "Box": [], "Point": []}
    for obj, aff in (("Bag", "lift"), ("Chair", "sit")):
        for split in ("Test", "Train"):
            img = seen / "Img" / split / obj / aff / f"Img_{split}_{obj}_{aff}_1.jpg"
            box = seen / "Box" / split / obj / aff / f"Img_{split}_{obj}_{aff}_1.json"
            pts = seen / "Point" / split / obj / f"Point_{split}_{obj}_1.txt"
            sources = (f"Img_Test_{obj}_{aff}_1.jpg", f"Img_Test_{obj}_{aff}_1.json", f"Point_Test_{obj}_1.txt")
            for path, source in zip((img, box, pts), sources):
                path.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(SAMPLES / source, path)
            if split == "Test":
                lists["Img"].append(str(img.relative_to(root)))
                lists["Box"].append(str(box.relative_to(root)))
                lists["Point"].append(str(pts.relative_to(root)))
    for kind, lines in lists.items():
        (seen / f"{kind}_Test.txt").write_text("\n".join(lines) + "\n")
    return root


def build_small_checkpoint(path: Path, seed: int = 0) -> Path:
    """A fast model with fresh seeded weights, saved as a checkpoint.

    The weight matrices are drawn with Kaiming-normal scale: PyTorch's default
    initialisation shrinks activations layer by layer, so that a fresh network
    answers nearly the same whatever the box; this one visibly depends on it.
    """
    torch.manual_seed(seed)
    model = IAG(SMALL_CONFIG)
    with torch.no_grad():
        for parameter in model.parameters():
            if parameter.dim() >= 2:
                torch.nn.init.kaiming_normal_(parameter)
    iag.save_checkpoint(path, model)
    return path


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    return build_tiny_tree(tmp_path_factory.mktemp("piad"))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    return build_small_checkpoint(tmp_path_factory.mktemp("model") / "small.pt")


@pytest.fixture(scope="module")
def context(tree, checkpoint) -> ExplorerContext:
    grounder = Grounder(iag.load_model(checkpoint), device="cpu")
    return ExplorerContext({"small": grounder}, DatasetCatalog.scan(tree, "Seen"))


def _state_on(context: ExplorerContext, name: str = "Img_Test_Chair_sit_1") -> ExplorerState:
    state = ExplorerState(context)
    item = context.catalog.image(name)
    state.set_image(context.dataset_image(item))
    state.set_cloud(context.dataset_cloud(context.catalog.default_cloud(item)))
    return state


# ------------------------------------------------------------------ dataset index


def test_catalog_reads_lists_and_names(tree):
    catalog = DatasetCatalog.scan(tree, "Seen")
    assert sorted(i.name for i in catalog.images) == [
        "Img_Test_Bag_lift_1", "Img_Test_Chair_sit_1", "Img_Train_Bag_lift_1", "Img_Train_Chair_sit_1",
    ]
    assert sorted(c.name for c in catalog.clouds) == [
        "Point_Test_Bag_1", "Point_Test_Chair_1", "Point_Train_Bag_1", "Point_Train_Chair_1",
    ]
    chair = catalog.image("Img_Test_Chair_sit_1")
    assert (chair.object_class, chair.affordance, chair.split) == ("Chair", "sit", "Test")
    assert chair.box_path.name == "Img_Test_Chair_sit_1.json"
    assert chair.paired_cloud.name == "Point_Test_Chair_1.txt"  # line 2 of Point_Test.txt
    assert catalog.default_cloud(chair).path == chair.paired_cloud
    # A training image has no pair; its default cloud is one of its class in its split.
    train = catalog.image("Img_Train_Bag_lift_1")
    assert train.paired_cloud is None and catalog.default_cloud(train).name == "Point_Train_Bag_1"


def test_catalog_filters(tree):
    catalog = DatasetCatalog.scan(tree, "Seen")
    assert [i.name for i in catalog.filter_images("Test", "Bag", ALL)] == ["Img_Test_Bag_lift_1"]
    assert [i.name for i in catalog.filter_images(ALL, ALL, "sit")] == ["Img_Test_Chair_sit_1", "Img_Train_Chair_sit_1"]
    assert catalog.filter_images("Test", "Chair", "lift") == []
    assert catalog.object_classes("Train") == ("Bag", "Chair")  # in OBJECTS order
    assert catalog.affordances(ALL, "Bag") == ("lift",)
    assert [c.name for c in catalog.clouds_for("Chair", "Test")] == ["Point_Test_Chair_1"]
    with pytest.raises(InputError, match="Img_Test_Nope"):
        catalog.image("Img_Test_Nope")


def test_catalog_bad_roots(tmp_path, tree):
    with pytest.raises(DatasetError, match="no such folder"):
        DatasetCatalog.scan(tmp_path / "missing")
    with pytest.raises(DatasetError, match="Unseen"):
        DatasetCatalog.scan(tree, "Unseen")  # the tree has Seen/ only
    (tmp_path / "empty" / "Seen").mkdir(parents=True)
    with pytest.raises(DatasetError, match="no PIAD images"):
        DatasetCatalog.scan(tmp_path / "empty")


# ------------------------------------------------------------------ boxes


def test_clamp_box_orders_clips_and_keeps_a_minimum():
    assert clamp_box((50, 40, 10, 20), (100, 80)) == (10.0, 20.0, 50.0, 40.0)
    assert clamp_box((-30, -5, 130, 90), (100, 80)) == (0.0, 0.0, 100.0, 80.0)
    # A click without a drag: grown to 2 px around the point.
    assert clamp_box((40, 30, 40, 30), (100, 80)) == (39.0, 29.0, 41.0, 31.0)
    # At the border it slides back inside.
    assert clamp_box((100, 80, 100, 80), (100, 80)) == (98.0, 78.0, 100.0, 80.0)
    with pytest.raises(InputError, match="NaN or infinite"):
        clamp_box((0, 0, float("nan"), 3), (100, 80))
    with pytest.raises(InputError, match="4 numbers"):
        clamp_box((0, 0, 3), (100, 80))


def test_set_box_clamps_and_versions(context):
    state = _state_on(context)
    width, height = state.image.size
    version = state.version
    kept = state.set_box("object", (width + 50, 10, 100, -20))
    assert kept == (100.0, 0.0, float(width), 10.0)
    assert state.boxes["object"] == kept and state.version == version + 1
    state.set_box("object", kept)  # no change, no new version
    assert state.version == version + 1
    assert state.set_box("subject", None) is None and state.boxes["subject"] is None
    with pytest.raises(InputError, match="cannot be removed"):
        state.set_box("object", None)
    with pytest.raises(InputError, match="subject, object"):
        state.set_box("hand", (0, 0, 1, 1))
    state.reset_boxes()
    expected = read_labelme_boxes(SAMPLES / "Img_Test_Chair_sit_1.json")
    assert np.allclose(state.boxes["object"], expected.object) and np.allclose(state.boxes["subject"], expected.subject)
    with pytest.raises(InputError, match="image first"):
        ExplorerState(context).set_box("object", (0, 0, 5, 5))


# ------------------------------------------------------------------ grounding


def test_grounding_matches_the_grounder_and_follows_box_changes(context, checkpoint):
    state = _state_on(context)
    first = state.ground()
    assert first is not None and state.is_current and first.seconds > 0
    # Independently: the public Grounder on the files themselves.
    grounder = Grounder(iag.load_model(checkpoint))
    image = load_image(SAMPLES / "Img_Test_Chair_sit_1.jpg")
    expected = grounder.ground(
        grounder.prepare_image(image, read_labelme_boxes(SAMPLES / "Img_Test_Chair_sit_1.json")),
        grounder.prepare_cloud(read_piad_points(SAMPLES / "Point_Test_Chair_1.txt").points),
    )
    np.testing.assert_allclose(first.grounding.heatmap, expected.heatmap, atol=1e-5)
    np.testing.assert_allclose(first.grounding.similarity, expected.similarity, atol=1e-4)
    assert [name for name, _ in first.grounding.top] == [name for name, _ in expected.top]

    # A new object box re-grounds on the same cached encoding.
    prepared = state.prepared
    width, height = state.image.size
    state.set_box("object", (0, 0, width / 3, height / 3))
    assert not state.is_current
    second = state.ground()
    assert state.prepared is prepared and second.version == state.version
    expected_box = grounder.ground(
        grounder.prepare_image(image, iag.data.io.BoxPair(object=(0, 0, width / 3, height / 3), subject=state.boxes["subject"])),
        grounder.prepare_cloud(read_piad_points(SAMPLES / "Point_Test_Chair_1.txt").points),
    )
    np.testing.assert_allclose(second.grounding.heatmap, expected_box.heatmap, atol=1e-5)
    assert not np.allclose(second.grounding.heatmap, first.grounding.heatmap, atol=1e-4)


def answer_of(result, threshold: float = 0.5) -> str:
    """The top line's answer, computed here: the top-1 and its probability, the share of points at or above the
    threshold counted one by one, then the next two."""
    (name, p), *others = result.grounding.top
    above = sum(1 for value in result.grounding.heatmap.tolist() if value >= threshold)
    share = 100 * above / len(result.grounding.heatmap)
    line = f"**{name} {100 * p:.0f}%**, on {share:.0f}% of the points"
    return line, " · then " + ", ".join(f"{n} {100 * q:.0f}%" for n, q in others)


def test_summary_says_what_an_object_gate_reads_the_cloud_as(tree):
    """With a gated model the top line names the class the object head reads, with its probability, between
    the network's top-3 and the file's class's ranking; the Heatmap table lists the head's top-3 classes."""
    torch.manual_seed(3)
    model = IAG(dataclasses.replace(SMALL_CONFIG, object_gate=True)).eval()
    context = ExplorerContext({"gated": Grounder(model, device="cpu")}, DatasetCatalog.scan(tree, "Seen"))
    state = _state_on(context)
    result = state.ground()
    classes = result.grounding.object_classes
    assert len(classes) == 3
    name, p = classes[0]
    reads = f"the cloud reads as {a_class(name)} ({100 * p:.0f}%)"
    answer, rest = answer_of(result)
    text = summary_text(state)
    assert text.startswith(answer) and rest + "  \nas a Chair: " in text
    # The gate's reading comes after the answer, folded one click away.
    assert f"<summary>why: the object " in text and f"{reads}</details>" in text
    assert text.index("as a Chair: ") < text.index("<details>")
    table = affordance_table(state)
    assert "| the cloud reads as | probability |" in table
    assert photo_crop_view(state) is None  # no photo reading: no crop to show
    assert all(f"| {n} | {100 * q:.1f}% |" in table for n, q in classes)


def test_summary_asks_for_the_class_where_the_gate_is_unsure_and_none_is_known(tree):
    """A gated model unsure of the class of a cloud with none: the top line asks the user to name it; once named,
    the ranking takes its place; a sure gate asks nothing."""
    torch.manual_seed(3)
    model = IAG(dataclasses.replace(SMALL_CONFIG, object_gate=True)).eval()
    context = ExplorerContext({"gated": Grounder(model, device="cpu")}, DatasetCatalog.scan(tree, "Seen"))
    state = _state_on(context)
    buffer = io.BytesIO()
    np.save(buffer, read_piad_points(SAMPLES / "Point_Test_Chair_1.txt").points)
    state.set_cloud(read_cloud_upload(buffer.getvalue(), "chair.npy", context.upload_key("chair.npy")))
    grounding = state.ground().grounding
    assert grounding.object_unsure and grounding.object_classes[0][1] < UNSURE_OBJECT  # untrained: about 1 / 23 each
    asks = "unsure what the object is, so is the top-1: name it under Heatmap > Object class"
    assert asks in summary_text(state)
    state.set_object_class("Chair")
    assert asks not in summary_text(state) and "\nas a Chair: " in summary_text(state)
    state.set_object_class(None)
    sure = grounding._replace(object_classes=(("Chair", UNSURE_OBJECT),) + grounding.object_classes[1:])
    state.result = dataclasses.replace(state.result, grounding=sure)
    assert asks not in summary_text(state) and "the cloud reads as a Chair (50%)" in summary_text(state)


def test_summary_ranks_the_clouds_class_and_not_an_unnamed_cloud(context):
    """The top line adds the cloud's class's affordances, ranked among themselves; a cloud without a class gets none."""
    state = _state_on(context)
    result = state.ground()
    logits = result.grounding.logits.astype(np.float64)
    sit, move = logits[iag.AFFORDANCES.index("sit")], logits[iag.AFFORDANCES.index("move")]
    p_sit = 1 / (1 + np.exp(move - sit))
    best, other = (("sit", p_sit), ("move", 1 - p_sit)) if p_sit >= 0.5 else (("move", 1 - p_sit), ("sit", p_sit))
    text = summary_text(state)
    answer, rest = answer_of(result)
    assert text.startswith(answer) and rest + "  \nas a Chair: " in text
    state.threshold = 0.8  # the share follows the threshold
    assert summary_text(state).startswith(answer_of(result, 0.8)[0])
    state.threshold = 0.5
    assert f"as a Chair: **{best[0]} {100 * best[1]:.0f}%** · {other[0]} {100 * other[1]:.0f}%" in text
    buffer = io.BytesIO()
    np.save(buffer, read_piad_points(SAMPLES / "Point_Test_Chair_1.txt").points)
    state.set_cloud(read_cloud_upload(buffer.getvalue(), "chair.npy", context.upload_key("chair.npy")))
    state.ground()
    text = summary_text(state)
    assert text.startswith("**") and "\nas " not in text and "cloud `chair.npy`" in text
    # The user names the class of a cloud that has none; a new cloud forgets it, a model switch keeps it.
    version = state.version
    state.set_object_class("Chair")
    assert state.version == version and state.object_class == "Chair"  # nothing to re-ground
    grounded = state.result.grounding
    assert f"as a Chair: **{grounded.top_for('Chair')[0][0]}" in summary_text(state)
    assert "| as a Chair | among its affordances |" in affordance_table(state)
    state.set_model(state.model)
    assert state.object_class == "Chair"
    upload = state.cloud
    turned = dataclasses.replace(upload, key=("oriented", upload.key, "z", ()), source="oriented")  # as the Up axis makes it
    state.set_cloud(turned)
    assert state.object_class == "Chair"  # the same file turned: still the class the user named
    with pytest.raises(InputError, match="'Sofa'"):
        state.set_object_class("Sofa")
    state.set_object_class(None)
    assert state.object_class is None and "\nas " not in summary_text(state)
    state.set_object_class("Bag")
    chair = context.dataset_cloud(context.catalog.default_cloud(context.catalog.image("Img_Test_Chair_sit_1")))
    state.set_cloud(chair)
    assert state.object_class == "Chair"  # the file's own class again


def test_cloud_is_encoded_once_per_model(context, monkeypatch):
    grounder = context.grounder("small")
    calls = []
    original = grounder.prepare_cloud
    monkeypatch.setattr(grounder, "prepare_cloud", lambda points: calls.append(1) or original(points))
    item = context.catalog.clouds_for("Bag", "Train")[0]
    cloud = context.dataset_cloud(item)
    state_a, state_b = ExplorerState(context), ExplorerState(context)
    state_a.set_cloud(cloud)
    state_b.set_cloud(cloud)
    assert state_a.prepared is state_b.prepared and len(calls) == 1


def test_switching_models_re_encodes_and_re_grounds(context, tmp_path):
    other = Grounder(iag.load_model(build_small_checkpoint(tmp_path / "other.pt", seed=1)))
    both = ExplorerContext({"small": context.grounder("small"), "other": other}, context.catalog)
    state = _state_on(both)
    first, prepared = state.ground(), state.prepared
    state.set_model("other")
    assert state.prepared is not prepared and not state.is_current
    second = state.ground()
    assert second.model == "other" and not np.allclose(second.grounding.heatmap, first.grounding.heatmap, atol=1e-3)
    state.set_model("small")
    assert state.prepared is prepared  # the first model's encoding was kept
    np.testing.assert_array_equal(state.ground().grounding.heatmap, first.grounding.heatmap)
    with pytest.raises(InputError, match="small, other"):
        state.set_model("large")


def test_ground_without_inputs_says_why(context):
    state = ExplorerState(context)
    assert state.ground() is None and "no point cloud" in state.problem
    state.set_cloud(context.dataset_cloud(context.catalog.clouds_for("Bag")[0]))
    assert state.ground() is None and "no image" in state.problem


def test_ground_truth_and_metrics_of_the_pair(context):
    state = _state_on(context, "Img_Test_Bag_lift_1")
    result = state.ground()
    labels = read_piad_points(SAMPLES / "Point_Test_Bag_1.txt").labels
    lift = iag.AFFORDANCES.index("lift")
    assert state.gt_affordance() == "lift"
    np.testing.assert_array_equal(state.ground_truth(), labels[:, lift])
    expected = per_sample_metrics(result.grounding.heatmap, labels[:, lift])
    found = state.metrics()
    for name in ("AUC", "aIOU", "SIM", "MAE"):
        assert found[name] == pytest.approx(float(expected[name][0]))
    assert found["MAE"] == pytest.approx(float(np.mean(np.abs(result.grounding.heatmap - labels[:, lift]))))
    state.set_gt_column("contain")
    np.testing.assert_array_equal(state.ground_truth(), labels[:, iag.AFFORDANCES.index("contain")])
    state.set_gt_column(IMAGE_AFFORDANCE)
    with pytest.raises(InputError):
        state.set_gt_column("fly")


def test_clients_keep_their_own_state(context):
    a, b = _state_on(context, "Img_Test_Chair_sit_1"), _state_on(context, "Img_Test_Chair_sit_1")
    a.ground(), b.ground()
    before = b.result.grounding.heatmap.copy()
    a.set_box("object", (0, 0, 30, 30))
    a.set_colormap("viridis")
    a.select(row=5, column=3)
    a.ground()
    assert b.boxes["object"] != a.boxes["object"] and b.colormap == "grey-red" and b.selected_row is None
    np.testing.assert_array_equal(b.result.grounding.heatmap, before)
    assert not np.allclose(a.result.grounding.heatmap, before, atol=1e-4)


def test_selection_and_sa3_centres(context):
    state = _state_on(context)
    centres = state.sa3_centres()
    assert centres.shape == (64, 3)
    # The centres are points of the network's (normalised) cloud.
    network = state.prepared.network_points[0].T.numpy()
    assert np.min(np.linalg.norm(network[None] - centres[:, None], axis=2), axis=1).max() < 1e-5
    with pytest.raises(InputError, match="0..63"):
        state.select(row=64)
    with pytest.raises(InputError, match="0..15"):
        state.select(column=-1)


# ------------------------------------------------------------------ uploads


def _png_bytes(size=(64, 48)) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", size, (10, 200, 30)).save(buffer, format="PNG")
    return buffer.getvalue()


def test_image_upload_validation():
    image = read_image_upload(_png_bytes(), "../../etc/photo.png")
    assert image.name == "photo.png" and image.size == (64, 48) and image.tensor.shape == (3, 224, 224)
    with pytest.raises(FileFormatError, match="notes.jpg"):
        read_image_upload(b"this is text, not a JPEG\n" * 20, "notes.jpg")
    with pytest.raises(InputError, match="JPEG, PNG or WebP"):
        read_image_upload(_png_bytes(), "photo.gif")
    with pytest.raises(InputError, match="empty"):
        read_image_upload(b"", "photo.png")
    with pytest.raises(InputError, match="20 MB"):
        read_image_upload(b"\0" * (MAX_UPLOAD_BYTES + 1), "big.png")


def test_a_phone_photo_stored_sideways_is_uploaded_upright():
    """The explorer shows an upload as the user's own viewer does (EXIF orientation applied), so boxes are drawn,
    and the photo read, upright."""
    stored = np.zeros((48, 64, 3), dtype=np.uint8)
    stored[:, :8] = (255, 0, 0)  # a red band down the stored image's left side
    exif = Image.Exif()
    exif[0x0112] = 6  # turn 90 degrees clockwise for display: the band comes along the top
    buffer = io.BytesIO()
    Image.fromarray(stored).save(buffer, format="JPEG", quality=100, exif=exif)
    image = read_image_upload(buffer.getvalue(), "phone.jpg")
    assert image.size == (48, 64)
    pixels = np.asarray(image.image).astype(int)
    assert (pixels[:6, :, 0] > 200).all() and (pixels[12:, :, 0] < 60).all()


def test_image_upload_pixel_cap():
    # 5000 x 4001 > 20 megapixels; PNG compresses the flat image far below the byte cap.
    buffer = io.BytesIO()
    Image.new("L", (5000, 4001), 0).save(buffer, format="PNG")
    with pytest.raises(FileFormatError, match="pixels"):
        read_image_upload(buffer.getvalue(), "huge.png")
    # A phone's 24-megapixel JPEG is taken, decoded at half its size: what the user then draws boxes on.
    photo = np.zeros((4000, 6000, 3), dtype=np.uint8)
    photo[:, 3000:] = (0, 0, 255)  # blue on the right half
    buffer = io.BytesIO()
    Image.fromarray(photo).save(buffer, format="JPEG", quality=90)
    image = read_image_upload(buffer.getvalue(), "phone.jpg")
    assert image.size == (3000, 2000)
    pixels = np.asarray(image.image).astype(int)
    assert (pixels[:, :1490, 2] < 40).all() and (pixels[:, 1510:, 2] > 215).all()


def test_cloud_upload_validation(context):
    text = (SAMPLES / "Point_Test_Bag_1.txt").read_bytes() if SAMPLES.is_dir() else None
    if text is not None:
        cloud = read_cloud_upload(text, "my_bag.txt", context.upload_key("my_bag.txt"))
        assert cloud.num_points == 2048 and cloud.labels.shape == (2048, 17) and cloud.object_class == "Bag"
    buffer = io.BytesIO()
    np.save(buffer, np.random.default_rng(0).normal(size=(3000, 3)).astype(np.float32))
    cloud = read_cloud_upload(buffer.getvalue(), "scan.npy", context.upload_key("scan.npy"))
    assert cloud.num_points == 3000 and cloud.labels is None
    state = ExplorerState(context)
    state.set_cloud(cloud)
    assert state.prepared.normalised.shape == (3000, 3)
    buffer = io.BytesIO()
    np.save(buffer, np.zeros((500_001, 3), dtype=np.float32))
    with pytest.raises(IagError, match="500,000"):
        read_cloud_upload(buffer.getvalue(), "dense.npy", context.upload_key("dense.npy"))
    with pytest.raises(IagError, match="broken.ply"):
        read_cloud_upload(b"ply\nthis is not a ply file\n", "broken.ply", context.upload_key("broken.ply"))


def test_upload_names_are_only_labels():
    assert safe_name("C:\\Users\\x\\..\\img.jpg") == "img.jpg"
    assert safe_name("/etc/passwd") == "passwd"
    assert safe_name("a\x00b\nc.png") == "abc.png"
    assert len(safe_name("x" * 500 + ".png")) == 60
    assert safe_name("") == "upload"


# ------------------------------------------------------------------ pictures


def test_colours():
    colours = heat_colors(np.array([0.0, 1.0, 0.5, 2.0]), "grey-red")
    assert colours[0].tolist() == [190, 190, 190] and colours[1].tolist() == [255, 0, 0]
    assert colours[2].tolist() == [222, 95, 95] and colours[3].tolist() == [255, 0, 0]
    viridis = heat_colors(np.array([0.0, 1.0]), "viridis")
    assert viridis[0].tolist() == [68, 1, 84] and viridis[1].tolist() == [253, 231, 37]
    mask = mask_colors(np.array([0.2, 0.5, 0.7]), 0.5)
    assert mask.tolist() == [[190, 190, 190], [255, 0, 0], [255, 0, 0]]


def test_object_regions_tile_the_roi():
    regions = object_regions((10.0, 20.0, 90.0, 100.0), (448, 448))
    assert regions.shape == (16, 4)
    # The right edge is widened by half a 7x7 cell: 16 network px = 32 px of this 448-px image.
    assert regions[0, :2].tolist() == [10.0, 20.0] and regions[15, 2:].tolist() == [122.0, 100.0]
    assert region_of_pixel(regions, 11, 21) == 0
    assert region_of_pixel(regions, 121, 99) == 15
    assert region_of_pixel(regions, 11 + 28, 21 + 20) == 5  # row 1, column 1
    assert region_of_pixel(regions, 5, 5) is None


# ------------------------------------------------------------------ scene geometry and the command line


def test_image_plane_pixels_and_rays():
    import contextlib

    import viser

    from explorer.scene import IMAGE_CENTRE, SceneView

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = SceneView(server.scene)
        view.show_image(Image.new("RGB", (400, 300)))
        assert view.render_size == pytest.approx((2.4, 1.8))  # capped at 2.4 wide, aspect kept
        # Pixel (0, 0) is the top-left corner, in world +y up and -x left of the plane's centre.
        np.testing.assert_allclose(view.pixel_to_world(0, 0), IMAGE_CENTRE + [-1.2, 0.9, 0.0])
        np.testing.assert_allclose(view.pixel_to_world(400, 300), IMAGE_CENTRE + [1.2, -0.9, 0.0])
        for x, y in ((0.0, 0.0), (123.0, 45.0), (400.0, 300.0)):
            assert view.world_to_pixel(view.pixel_to_world(x, y)) == pytest.approx((x, y))
            camera = np.array([0.7, 0.4, 5.6])
            assert view.ray_to_pixel(camera, view.pixel_to_world(x, y) - camera) == pytest.approx((x, y))
        assert view.ray_to_pixel(np.array([0.0, 0.0, 5.0]), np.array([0.0, 0.0, 1.0])) is None  # pointing away
        local = view.pixel_to_local(np.array([[0.0, 0.0, 400.0, 300.0]]))
        np.testing.assert_allclose(local, [[-1.2, -0.9, 1.2, 0.9]])  # local y grows downwards like pixels
    finally:
        server.stop()


def test_loopback_detection():
    from explorer.server import is_loopback

    assert all(is_loopback(h) for h in ("127.0.0.1", "127.1.2.3", "::1", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "192.168.1.20", "::", "example.org"))


def test_command_line_errors_are_messages(tmp_path, checkpoint, capsys, monkeypatch):
    from explorer import launch

    assert launch.main(["--data", str(tmp_path / "nope"), "--checkpoint", str(checkpoint)]) == 2
    err = capsys.readouterr().err
    assert "iag-explore: error:" in err and "nope" in err and "no such folder" in err and "Traceback" not in err

    assert launch.main(["--checkpoint", str(tmp_path / "missing.pt"), "--data", str(tmp_path)]) == 2
    assert "missing.pt: no such checkpoint file" in capsys.readouterr().err

    # Without arguments the bundled assets are used; when absent, the message says how to make them.
    monkeypatch.setattr(launch, "DEFAULT_DATA", tmp_path / "assets" / "synthpiad")
    monkeypatch.setattr(launch, "DEFAULT_CHECKPOINT", tmp_path / "assets" / "demo_model.pt")
    assert launch.main([]) == 2
    err = capsys.readouterr().err
    assert "iag-synth" in err and "--data" in err
    (tmp_path / "assets" / "synthpiad").mkdir(parents=True)
    assert launch.main([]) == 2
    err = capsys.readouterr().err
    assert "demo_model.pt" in err and "--checkpoint" in err

    # Listening beyond loopback is announced before anything else happens.
    assert launch.main(["--host", "0.0.0.0", "--data", str(tmp_path / "nope"), "--checkpoint", str(checkpoint)]) == 2
    assert "warning: listening on 0.0.0.0, not on loopback" in capsys.readouterr().err


def test_a_taken_port_moves_to_the_next_free_one(context):
    import socket

    from explorer.app import ExplorerApp

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        app = ExplorerApp(context, host="127.0.0.1", port=port)
        try:
            assert app.port != port and app.port > 0
            assert app.url == f"http://127.0.0.1:{app.port}"
        finally:
            app.stop()


def test_summary_says_what_the_cloud_and_the_photo_read_when_both_name_the_class(tree):
    """With photo_object the top line names the gate's class and each reading alone; the Heatmap table has
    a table for each."""
    torch.manual_seed(4)
    config = dataclasses.replace(SMALL_CONFIG, image_backbone="efficientnet_lite0", object_gate=True, photo_object=True)
    model = IAG(config).eval()
    context = ExplorerContext({"photo": Grounder(model, device="cpu")}, DatasetCatalog.scan(tree, "Seen"))
    state = _state_on(context)
    grounding = state.ground().grounding
    (name, p), (cloud, p_cloud), (photo, p_photo) = grounding.object_classes[0], grounding.cloud_classes[0], grounding.photo_classes[0]
    reads = (f"the object reads as {a_class(name)} ({100 * p:.0f}%): the cloud alone {cloud} "
             f"{100 * p_cloud:.0f}%, the photo alone {photo} {100 * p_photo:.0f}%")
    assert f"{reads}</details>" in summary_text(state) and "\nas a Chair: " in summary_text(state)
    # The Heatmap folder shows the crop the photo reading sees: the current object box's.
    from iag.inference import photo_crop_pixels

    np.testing.assert_array_equal(photo_crop_view(state), photo_crop_pixels(state.prepared_image()))
    before = photo_crop_view(state)
    x1, y1, x2, y2 = state.boxes["object"]
    state.set_box("object", (x1, y1, (x1 + x2) / 2, (y1 + y2) / 2))
    state.ground()
    assert not np.array_equal(photo_crop_view(state), before)
    table = affordance_table(state)
    for title, classes in (("the object reads as", grounding.object_classes), ("the cloud alone", grounding.cloud_classes),
                           ("the photo alone", grounding.photo_classes)):
        assert f"| {title} | probability |" in table
        assert all(f"| {n} | {100 * q:.1f}% |" in table for n, q in classes)
