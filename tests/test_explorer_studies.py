"""The explorer's studies and exports without a browser: grid layout, cloud and image sets,
batched studies against one-pair groundings, labels, corruptions, model comparison, the scene
nodes, and the PNG / PLY / NPZ bytes decoded independently."""

from __future__ import annotations

import io
import json
import re
import shutil
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

import iag
from iag.constants import AFFORDANCE_INDEX, AFFORDANCES
from iag.data.corrupt import CORRUPTIONS, DEFAULT_LEVELS, corrupt, corruption_rng
from iag.errors import InputError
from iag.inference import Grounder
from iag.data.io import read_piad_points
from iag.evaluation.metrics import per_sample_metrics
from iag.synth.dataset import format_point_file

from explorer.catalog import DatasetCatalog
from explorer.colors import heat_colors, mask_colors
from explorer.panels.export import (
    BROWSER_FOOT_PX,
    BROWSER_HEAD_PX,
    browser_png,
    export_name,
    figure_png,
    main_view,
    npz_bytes,
    paper_figure,
    ply_bytes,
    view_of_camera,
)
from explorer.studies import (
    MAX_CELLS,
    AllModels,
    Corruptions,
    ManyClouds,
    ManyImages,
    StudyScene,
    cell_colours,
    choose_clouds,
    choose_images,
    fit_titles,
    grid_layout,
    prepare_image,
    run_study,
    short_title,
)
from explorer.context import ExplorerContext
from explorer.inputs import ImageData
from explorer.state import ExplorerState

from test_explorer_state import SAMPLES, build_small_checkpoint, build_tiny_tree

# ------------------------------------------------------------------ builders (also used by the browser tests)


pytestmark = pytest.mark.usefixtures("app_threads")


def _shifted_boxes(source: Path, target: Path, dx: float, scale: float) -> None:
    """A copy of a LabelMe file with the object box moved by ``dx`` pixels and scaled about its centre."""
    doc = json.loads(source.read_text())
    for shape in doc["shapes"]:
        if shape["label"] == "object":
            (x1, y1), (x2, y2) = shape["points"]
            cx, cy, hw, hh = (x1 + x2) / 2 + dx, (y1 + y2) / 2, (x2 - x1) / 2 * scale, (y2 - y1) / 2 * scale
            shape["points"] = [[cx - hw, cy - hh], [cx + hw, cy + hh]]
    target.write_text(json.dumps(doc))


def build_study_tree(root: Path) -> Path:
    """:func:`build_tiny_tree` and, in the training split (found by name): three more Bag clouds
    (rotated copies of the Bag sample), two Mug clouds (jittered copies, named Mug), and two more
    Bag/lift images (the Bag sample with its object box moved)."""
    build_tiny_tree(root)
    seen = root / "Seen"
    bag = read_piad_points(SAMPLES / "Point_Test_Bag_1.txt")
    for n, cls, kind, level in ((2, "Bag", "rotate_so3", 0.15), (3, "Bag", "rotate_so3", 0.3), (4, "Bag", "rotate_so3", 0.45),
                                (1, "Mug", "jitter_relative", 0.01), (2, "Mug", "jitter_relative", 0.02)):
        points, index = corrupt(bag.points.astype(np.float64), kind, level, corruption_rng(n, len(cls)))
        path = seen / "Point" / "Train" / cls / f"Point_Train_{cls}_{n}.txt"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(format_point_file(f"{cls.lower()}{n}", cls, points, bag.labels[index]))
    for n, dx, scale in ((2, 40.0, 1.3), (3, -30.0, 0.7)):
        folder = seen / "Img" / "Train" / "Bag" / "lift"
        shutil.copyfile(SAMPLES / "Img_Test_Bag_lift_1.jpg", folder / f"Img_Train_Bag_lift_{n}.jpg")
        boxes = seen / "Box" / "Train" / "Bag" / "lift"
        _shifted_boxes(SAMPLES / "Img_Test_Bag_lift_1.json", boxes / f"Img_Train_Bag_lift_{n}.json", dx, scale)
    return root


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    return build_study_tree(tmp_path_factory.mktemp("piad"))


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> list[Path]:
    folder = tmp_path_factory.mktemp("models")
    return [build_small_checkpoint(folder / "small.pt", seed=0), build_small_checkpoint(folder / "other.pt", seed=1)]


@pytest.fixture(scope="module")
def context(tree, checkpoints) -> ExplorerContext:
    grounders = {"small": Grounder(iag.load_model(checkpoints[0])), "other": Grounder(iag.load_model(checkpoints[1]))}
    return ExplorerContext(grounders, DatasetCatalog.scan(tree, "Seen"))


def _state_on(context: ExplorerContext, name: str = "Img_Test_Bag_lift_1") -> ExplorerState:
    state = ExplorerState(context)
    item = context.catalog.image(name)
    state.set_image(context.dataset_image(item))
    state.set_cloud(context.dataset_cloud(context.catalog.default_cloud(item)))
    return state


def _one_pair(context: ExplorerContext, state: ExplorerState, cloud, model: str = "small", image=None, boxes=None):
    """The plain one-pair grounding the studies must agree with."""
    prepared_image = state.prepared_image() if image is None else prepare_image(context, image, boxes)
    grounding, _ = context.ground(prepared_image, context.prepared_cloud(cloud, model), model)
    return grounding


def _sim(pred: np.ndarray, truth: np.ndarray) -> float:
    p = pred / (pred.sum() + 1e-12)
    t = truth / (truth.sum() + 1e-12)
    return float(np.minimum(p, t).sum())


# ------------------------------------------------------------------ layout


def test_grid_layout_rows_columns_and_spacing():
    layout = grid_layout(12)
    assert layout.columns == 4
    xs, ys = np.unique(np.round(layout.positions[:, 0], 6)), np.unique(np.round(layout.positions[:, 1], 6))
    assert len(xs) == 4 and len(ys) == 3
    # Normalised clouds fit a unit sphere: neighbours at least 2.2 apart never touch, labels included.
    assert np.diff(xs).min() >= 2.2 and np.diff(ys).min() >= 2.2
    # Row-major from the top left, centred on the origin.
    assert layout.positions[0, 0] < layout.positions[1, 0] and layout.positions[0, 1] > layout.positions[4, 1]
    np.testing.assert_allclose([xs.mean(), ys.mean()], [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(layout.positions[:, 2], 0.0)

    assert grid_layout(3).columns == 3 and len(np.unique(grid_layout(3).positions[:, 1])) == 1  # one row up to 4
    narrow = grid_layout(12, columns=2)
    assert narrow.columns == 2 and len(np.unique(np.round(narrow.positions[:, 1], 6))) == 6
    assert grid_layout(2, columns=8).columns == 2

    # The lead image sits left of every copy, the thumbnail left of its own cloud.
    lead = grid_layout(5, lead=True)
    assert lead.lead[0] + 1.2 < lead.positions[:, 0].min() - 1.0
    thumbs = grid_layout(4, thumbnails=True)
    right_edge_of_thumb = thumbs.thumb_offset[0] + thumbs.thumb_size[0] / 2
    assert right_edge_of_thumb <= -1.0  # left of the cloud's unit sphere
    left_edge_of_thumb = thumbs.thumb_offset[0] - thumbs.thumb_size[0] / 2
    gaps = np.diff(np.sort(thumbs.positions[:, 0]))
    assert gaps.min() + left_edge_of_thumb >= 1.0 + 0.2  # clear of the cloud on its left

    for bad in (0, MAX_CELLS + 1):
        with pytest.raises(InputError, match="copies"):
            grid_layout(bad)
    with pytest.raises(InputError, match="columns"):
        grid_layout(4, columns=-1)


# ------------------------------------------------------------------ sets


def test_choose_clouds_same_class_other_classes(context):
    catalog = context.catalog
    pair = catalog.cloud(catalog.image("Img_Test_Bag_lift_1").paired_cloud)
    same = choose_clouds(catalog, "same class", "Bag", 12, first=pair)
    assert [c.name for c in same] == [
        "Point_Test_Bag_1", "Point_Train_Bag_1", "Point_Train_Bag_2", "Point_Train_Bag_3", "Point_Train_Bag_4",
    ]
    assert [c.name for c in choose_clouds(catalog, "same class", "Bag", 2)] == ["Point_Test_Bag_1", "Point_Train_Bag_1"]
    # A first cloud leads the set even when it is not a test cloud.
    train = catalog.cloud(next(c.path for c in catalog.clouds if c.name == "Point_Train_Bag_3"))
    assert choose_clouds(catalog, "same class", "Bag", 3, first=train)[0].name == "Point_Train_Bag_3"

    # Other classes take turns in OBJECTS order (Mug before Bag there), test clouds first within a class.
    other = choose_clouds(catalog, "other classes", "Chair", 5)
    assert [c.name for c in other] == [
        "Point_Train_Mug_1", "Point_Test_Bag_1", "Point_Train_Mug_2", "Point_Train_Bag_1", "Point_Train_Bag_2",
    ]
    assert all(c.object_class != "Chair" for c in choose_clouds(catalog, "other classes", "Chair", MAX_CELLS))

    with pytest.raises(InputError, match="object class is unknown"):
        choose_clouds(catalog, "same class", None, 4)
    with pytest.raises(InputError, match="no cloud of class Knife"):
        choose_clouds(catalog, "same class", "Knife", 4)
    with pytest.raises(InputError, match="expected one of"):
        choose_clouds(catalog, "chosen by hand", "Bag", 4)


def test_choose_images(context):
    catalog = context.catalog
    assert [i.name for i in choose_images(catalog, "test images of the class", "Bag", 12)] == ["Img_Test_Bag_lift_1"]
    everything = [i.name for i in choose_images(catalog, "all images of the class", "Bag", 12)]
    assert everything == ["Img_Test_Bag_lift_1", "Img_Train_Bag_lift_1", "Img_Train_Bag_lift_2", "Img_Train_Bag_lift_3"]
    assert len(choose_images(catalog, "all images of the class", "Bag", 2)) == 2
    with pytest.raises(InputError, match="no test image of class Mug"):
        choose_images(catalog, "test images of the class", "Mug", 3)


# ------------------------------------------------------------------ studies


def test_many_clouds_batched_equals_one_pair_each(context, monkeypatch):
    state = _state_on(context)
    catalog = context.catalog
    items = choose_clouds(catalog, "same class", "Bag", 5) + choose_clouds(catalog, "other classes", "Bag", 3)
    study = run_study(ManyClouds(tuple(items), "mixed"), context, state)
    assert study.kind == "one image, many clouds" and len(study.cells) == 8
    assert study.lead is state.image and study.lead_boxes.object == pytest.approx(state.boxes["object"])
    assert 0.0 < study.ground_seconds <= study.seconds
    for item, shown in zip(items, study.cells):
        cloud = context.dataset_cloud(item)
        single = _one_pair(context, state, cloud)
        np.testing.assert_allclose(shown.values, single.heatmap, atol=2e-5)
        assert shown.cell.affordance == single.top[0][0]
        np.testing.assert_allclose(shown.points, context.prepared_cloud(cloud, "small").normalised)
        # Labels: class and name above; top-1 with its share and SIM (vs the lift column) below.
        assert shown.title == f"{cloud.object_class} · {cloud.name}"
        truth = cloud.labels[:, AFFORDANCE_INDEX["lift"]]
        if truth.max() > 0:
            sim = _sim(single.heatmap.astype(np.float64), truth.astype(np.float64))
            assert shown.caption == f"{single.top[0][0]} {100 * single.top[0][1]:.0f}% · SIM {sim:.2f}"
        else:
            assert shown.caption == f"{single.top[0][0]} {100 * single.top[0][1]:.0f}%"
    # Chair clouds have no lift labels: no SIM for them; the Mug copies (Bag labels) have one.
    assert [c.cell.sim is None for c in study.cells] == [c.object_class == "Chair" for c in map(context.dataset_cloud, items)]

    # The clouds stay encoded: running again encodes nothing.
    calls = []
    grounder = context.grounder("small")
    original = grounder.prepare_cloud
    monkeypatch.setattr(grounder, "prepare_cloud", lambda points: calls.append(1) or original(points))
    again = run_study(ManyClouds(tuple(items), "mixed"), context, state)
    assert calls == []
    np.testing.assert_array_equal(again.cells[3].values, study.cells[3].values)


def test_twelve_clouds_ground_in_one_study(context):
    """Twelve clouds in one study (how fast: benchmarks/unit_speeds.py, which prints the server time)."""
    state = _state_on(context)
    pool = list(context.catalog.clouds)
    items = tuple((pool * 3)[:12])
    run_study(ManyClouds(items), context, state)  # encodes (once) and warms up
    study = run_study(ManyClouds(items), context, state)
    assert len(study.cells) == 12
    assert 0.0 < study.ground_seconds <= study.seconds


def test_many_images_one_cloud(context):
    state = _state_on(context)
    catalog = context.catalog
    items = choose_images(catalog, "all images of the class", "Bag", 12)
    images = [context.dataset_image(item) for item in items]
    study = run_study(ManyImages(tuple((image, None) for image in images), "all"), context, state)
    assert study.kind == "one cloud, many images" and study.thumbnails and study.lead is None
    truth = state.cloud.labels[:, AFFORDANCE_INDEX["lift"]].astype(np.float64)
    for image, shown in zip(images, study.cells):
        single = _one_pair(context, state, state.cloud, image=image)
        np.testing.assert_allclose(shown.values, single.heatmap, atol=2e-5)
        assert shown.image is image and shown.boxes.object == pytest.approx(image.boxes.object)
        assert shown.title == image.name
        assert shown.caption.endswith(f"SIM {_sim(single.heatmap.astype(np.float64), truth):.2f}")
    # The moved boxes give other heatmaps.
    assert not np.allclose(study.cells[0].values, study.cells[2].values, atol=1e-4)

    # An image chosen by hand with boxes of its own: the whole image when none are given.
    upload = ImageData("upload.png", images[0].image, images[0].tensor, "upload")
    (cell,) = run_study(ManyImages(((upload, None),)), context, state).cells
    width, height = upload.size
    assert cell.boxes.object == (0.0, 0.0, float(width), float(height)) and cell.boxes.subject is None
    assert cell.cell.sim is None  # an upload has no affordance, so no ground truth


def test_robustness_matches_iag_corrupt(context):
    state = _state_on(context)
    cloud, prepared = state.cloud, state.prepared
    study = run_study(Corruptions(("partial",), (0.4,), seed=3), context, state)
    assert [c.name for c in study.cells] == ["clean", "partial 0.4", "ground truth partial 0.4"]
    clean, broken, truth_cell = study.cells
    points, index = corrupt(cloud.points.astype(np.float64), "partial", 0.4, corruption_rng(3, 0))
    np.testing.assert_allclose(broken.points, (points - prepared.centre) / prepared.scale, atol=1e-5)
    truth = cloud.labels[index, AFFORDANCE_INDEX["lift"]]
    np.testing.assert_allclose(truth_cell.values, truth)
    expected = per_sample_metrics(broken.values[None].astype(np.float64), truth[None].astype(np.float64))
    for name in ("AUC", "aIOU", "SIM", "MAE"):
        np.testing.assert_allclose(broken.cell.metrics[name], expected[name][0], rtol=1e-6, equal_nan=True)
    # The clean copy is the main grounding, and a partial cloud moves the heatmap.
    np.testing.assert_allclose(clean.values, _one_pair(context, state, cloud).heatmap, atol=2e-5)
    assert len(np.unique(index)) == round(0.6 * cloud.num_points)

    sweep = run_study(Corruptions(CORRUPTIONS), context, state)
    assert [c.name for c in sweep.cells] == ["clean"] + [f"{k} {DEFAULT_LEVELS[k]:g}" for k in CORRUPTIONS]
    with pytest.raises(InputError, match="corruption"):
        run_study(Corruptions(("melt",), (0.1,)), context, state)


def test_models_side_by_side(context):
    state = _state_on(context)
    study = run_study(AllModels(), context, state)
    assert [c.name for c in study.cells] == ["small", "other", "ground truth"]
    assert study.cells[0].title == "small (IAG)"
    for shown in study.cells[:2]:
        single = _one_pair(context, state, state.cloud, model=shown.name)
        np.testing.assert_allclose(shown.values, single.heatmap, atol=2e-5)
    assert not np.allclose(study.cells[0].values, study.cells[1].values, atol=1e-3)
    np.testing.assert_array_equal(study.cells[2].values, state.cloud.labels[:, AFFORDANCE_INDEX["lift"]])


def test_study_needs_its_inputs(context):
    state = ExplorerState(context)
    with pytest.raises(InputError, match="no image"):
        run_study(ManyClouds(tuple(context.catalog.clouds[:2])), context, state)
    state = _state_on(context)
    with pytest.raises(InputError, match="set is empty"):
        run_study(ManyClouds(()), context, state)
    with pytest.raises(InputError, match="set is empty"):
        run_study(ManyImages(()), context, state)


def test_colours_follow_the_display_settings(context):
    state = _state_on(context)
    study = run_study(Corruptions(("dropout",), (0.3,)), context, state)
    prediction, truth = study.cells[1], study.cells[2]
    np.testing.assert_array_equal(cell_colours(prediction, state), heat_colors(prediction.values))
    state.show_mask, state.threshold = True, 0.5
    np.testing.assert_array_equal(cell_colours(prediction, state), mask_colors(prediction.values, 0.5))
    np.testing.assert_array_equal(cell_colours(truth, state), heat_colors(truth.values))  # truth is never masked
    state.set_colormap("viridis")
    np.testing.assert_array_equal(cell_colours(truth, state), heat_colors(truth.values, "viridis"))


# ------------------------------------------------------------------ the scene


def test_scene_nodes_of_a_grid(context):
    import viser

    state = _state_on(context)
    study = run_study(ManyClouds(tuple(context.catalog.clouds[:6])), context, state)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = StudyScene(server.scene)
        colours = [cell_colours(c, state) for c in study.cells]
        layout = scene.show(study, colours, 0.02)
        assert len(scene.cells) == 6 and scene.lead is not None
        for nodes, cell, colour, centre in zip(scene.cells, study.cells, colours, layout.positions):
            np.testing.assert_allclose(nodes.cloud.position, centre)
            np.testing.assert_array_equal(nodes.cloud.colors, colour)
            assert nodes.caption.text == cell.caption
            assert nodes.thumb is None
        # "Chair · Point_Train_Chair_1" is too long for a label: every title is cut to its class.
        assert [n.title.text for n in scene.cells] == [c.object_class for c in context.catalog.clouds[:6]]
        first = scene.cells[0].cloud
        # Same shapes: updated in place (no new nodes); other columns move the copies.
        layout2 = scene.show(study, colours, 0.02, columns=2)
        assert scene.cells[0].cloud is first and layout2.columns == 2
        np.testing.assert_allclose(scene.cells[5].cloud.position, layout2.positions[5])
        images = run_study(ManyImages(((state.image, None), (state.image, None))), context, state)
        scene.show(images, [cell_colours(c, state) for c in images.cells], 0.02)
        assert len(scene.cells) == 2 and all(n.thumb is not None for n in scene.cells) and scene.lead is None
        scene.clear()
        assert scene.cells == [] and scene.lead is None
    finally:
        server.stop()


# ------------------------------------------------------------------ exports


def test_paper_figure_png(context):
    state = _state_on(context)
    study = run_study(Corruptions(("partial",), (0.5,)), context, state)
    plain = Image.open(io.BytesIO(figure_png(paper_figure(study, panel_size=120))))
    assert plain.format == "PNG"
    pixels = np.asarray(plain.convert("RGB"))
    np.testing.assert_array_equal(pixels[0, 0], [255, 255, 255])  # the paper's white background
    np.testing.assert_array_equal(pixels[-1, 0], [255, 255, 255])
    reddish = (pixels[:, :, 0].astype(int) - pixels[:, :, 1] > 60).mean()
    assert reddish > 0.01  # heatmap colours on the clouds, not only grey
    # Lead image + 3 copies + colour bar in one row; the truth row and images beside make it taller.
    taller = Image.open(io.BytesIO(figure_png(paper_figure(study, panel_size=120, truth_row=True, image_beside=True))))
    assert taller.height > 2 * plain.height and taller.width < plain.width  # no lead column, GT copy left out


def test_browser_png_on_white():
    render = np.zeros((200, 520, 4), dtype=np.uint8)
    render[60:100, 230:290] = (255, 0, 0, 255)
    head, foot = BROWSER_HEAD_PX, BROWSER_FOOT_PX
    decoded = np.asarray(Image.open(io.BytesIO(browser_png(render, "a title", crop=False))).convert("RGB"))
    assert decoded.shape == (200 + head + foot, 520, 3)
    np.testing.assert_array_equal(decoded[head + 5, 5], [255, 255, 255])  # transparent: white
    np.testing.assert_array_equal(decoded[head + 80, 260], [255, 0, 0])
    # Cut to the content with a 24-pixel margin (the red square 40 x 60 in 88 x 108), then widened
    # to 480 pixels for the title and the colour bar.
    cropped = np.asarray(Image.open(io.BytesIO(browser_png(render, "a title"))).convert("RGB"))
    assert cropped.shape == (40 + 48 + head + foot, 480, 3)
    red = np.flatnonzero((cropped[head + 24 + 20] == [255, 0, 0]).all(axis=1))
    assert (red.min(), red.max()) == ((480 - 108) // 2 + 24, (480 - 108) // 2 + 24 + 59)
    np.testing.assert_array_equal(cropped[head + 10, 240], [255, 255, 255])
    with pytest.raises(InputError, match="render"):
        browser_png(np.zeros((4, 4), dtype=np.uint8), "x")


def test_ply_and_npz_hold_what_is_shown(context, tmp_path):
    state = _state_on(context)
    study = run_study(Corruptions(("partial",), (0.5,)), context, state)
    layout = grid_layout(len(study.cells), lead=True)
    colours = [cell_colours(c, state) for c in study.cells]

    path = tmp_path / "shown.ply"
    path.write_bytes(ply_bytes(study, layout.positions, colours))
    cloud = trimesh.load(path, file_type="ply")
    expected = np.concatenate([c.points + p for c, p in zip(study.cells, layout.positions)])
    np.testing.assert_allclose(cloud.vertices, expected, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(cloud.colors)[:, :3], np.concatenate(colours))
    header = path.read_bytes().split(b"end_header\n")[0].decode()
    assert "comment cell 1: partial 0.5 (prediction)" in header and "property int cell" in header

    archive = np.load(io.BytesIO(npz_bytes(study, layout.positions)), allow_pickle=False)
    assert list(archive["names"]) == [c.name for c in study.cells]
    assert list(archive["shows"]) == ["prediction", "prediction", "ground truth"]
    assert str(archive["kind"]) == "robustness" and str(archive["image"]) == "Img_Test_Bag_lift_1"
    assert list(archive["affordances"]) == list(AFFORDANCES)
    broken = study.cells[1]
    np.testing.assert_array_equal(archive["values_1"], broken.values)
    np.testing.assert_array_equal(archive["points_1"], broken.cell.points.astype(np.float32))
    np.testing.assert_allclose(archive["shown_1"], broken.points + layout.positions[1], atol=1e-6)
    np.testing.assert_array_equal(archive["ground_truth_1"], broken.cell.ground_truth)
    np.testing.assert_allclose(archive["probabilities"][1], broken.cell.grounding.probabilities)
    assert archive["top1"][2] == "" and np.isnan(archive["probabilities"][2]).all()
    np.testing.assert_allclose(archive["sim"][:2], [c.cell.sim for c in study.cells[:2]], rtol=1e-6)


def test_main_view_export(context):
    state = _state_on(context)
    with pytest.raises(InputError, match="nothing to export"):
        main_view(state)
    state.ground()
    truth = state.ground_truth()
    study = main_view(state, (truth, "ground truth: lift"))
    assert study.kind == "pair" and [c.shows for c in study.cells] == ["prediction", "ground truth"]
    np.testing.assert_array_equal(study.cells[0].values, state.result.grounding.heatmap)
    assert study.cells[0].caption.endswith(f"SIM {state.metrics()['SIM']:.2f}")
    image = Image.open(io.BytesIO(figure_png(paper_figure(study, panel_size=100))))
    assert image.width > image.height  # image, prediction, truth in a row


def test_short_titles():
    assert short_title("Bag · Point_Test_Bag_1", 22) == "Bag · Point_Test_Bag_1"
    assert short_title("Display · Point_Test_Display_5", 20) == "Display"
    assert short_title("Img_Test_StorageFurniture_pull_12", 20) == "Img_Test_S…e_pull_12"
    assert len(short_title("Img_Test_StorageFurniture_pull_12", 20)) == 20
    fitting = ["Bag · Point_Test_Bag_1", "Mug · Point_Train_Mug_1"]
    assert fit_titles(fitting, 24) == fitting
    assert fit_titles(fitting + ["Chair · Point_Train_Chair_1", "upload.ply"], 24) == ["Bag", "Mug", "Chair", "upload.ply"]


def test_export_names_and_camera_views():
    when = datetime(2024, 5, 6, 7, 8, 9)
    assert export_name("one image, many clouds", ".png", when) == "iag_one-image-many-clouds_20240506-070809.png"
    assert re.fullmatch(r"iag_main-view_\d{8}-\d{6}\.npz", export_name("main view", ".npz"))
    assert view_of_camera((0, 0, 5), (0, 0, 0)) == pytest.approx((0.0, 0.0))
    assert view_of_camera((5, 0, 0), (0, 0, 0)) == pytest.approx((0.0, 90.0))
    elevation, azimuth = view_of_camera((-1, 1, 1), (0, 0, 0))
    assert elevation == pytest.approx(np.degrees(np.arcsin(1 / np.sqrt(3)))) and azimuth == pytest.approx(-45.0)
    assert view_of_camera((0, 9, 0), (0, 0, 0))[0] == 85.0  # clipped short of the pole


def test_hand_picked_list_dedupes_caps_and_clears():
    from types import SimpleNamespace

    from explorer.studies import HandPicked

    notes = []
    session = SimpleNamespace(notify=lambda title, body, error=False: notes.append((title, body)))
    listed = SimpleNamespace(content="")
    picked = HandPicked(session, listed, "cloud", name=lambda item: item[0], key=lambda item: item[1])
    assert listed.content == "No cloud chosen yet."
    picked.add(("a", 1))
    picked.add(("a again", 1))  # same key: not added twice
    picked.add(("b", 2))
    assert picked.items == [("a", 1), ("b", 2)]
    assert listed.content == "2 chosen: `a`, `b`"
    for n in range(3, MAX_CELLS + 5):
        picked.add((f"c{n}", n))
    assert len(picked.items) == MAX_CELLS
    assert notes and notes[-1] == ("List full", f"at most {MAX_CELLS} clouds in a study")
    picked.clear()
    assert picked.items == [] and listed.content == "No cloud chosen yet."
    # Without a key every addition counts (the same image with other boxes is another entry).
    images = HandPicked(session, listed, "image", name=lambda item: item)
    images.add("x")
    images.add("x")
    assert images.items == ["x", "x"] and listed.content == "2 chosen: `x`, `x`"
