"""Each shared helper has one home: these tests fail when a second copy drifts from it.

Colours, the PLY writer, the cloud check, PIAD names and folders, the
neighbour search and the weights reader are each used from several layers;
here the users are compared with each other and with independent
computations.
"""

from __future__ import annotations

import ast
import io
from pathlib import Path

import numpy as np
import pytest
import torch
import torchvision
from PIL import Image

import iag
from iag import render
from iag.network import ops
from iag.render import colours
from iag.errors import CheckpointError, DatasetError, InputError
from iag.data.io import BoxPair

from conftest import REPO
SMALL = dict(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25)


# --------------------------------------------------------------------- colours


def test_every_layer_colours_a_heatmap_the_same():
    from explorer.colors import heat_colors, mask_colors
    from iag.cli.infer import heatmap_colours

    values = np.concatenate([np.linspace(-0.2, 1.2, 301), np.random.default_rng(0).random(500)])
    # Independent: the paper's map written out.
    h = np.clip(values, 0.0, 1.0)[:, None]
    paper = np.rint((1 - h) * np.array([190.0, 190.0, 190.0]) + h * np.array([255.0, 0.0, 0.0])).astype(np.uint8)
    for got in (heat_colors(values), heat_colors(values, "grey-red"), heatmap_colours(values),
                render.colour_map(values), colours.colour_map(values, "grey-red")):
        np.testing.assert_array_equal(got, paper)
    from matplotlib import colormaps

    viridis = np.rint(colormaps["viridis"](np.clip(values, 0, 1))[:, :3] * 255).astype(np.uint8)
    np.testing.assert_array_equal(heat_colors(values, "viridis"), viridis)
    np.testing.assert_array_equal(render.colour_map(values, "viridis"), viridis)
    np.testing.assert_array_equal(mask_colors(values, 0.5), paper[[0]].repeat(len(values), 0) * (values < 0.5)[:, None]
                                  + np.array([255, 0, 0], np.uint8) * (values >= 0.5)[:, None])


def test_boxes_have_one_yellow_and_one_red_in_the_browser_and_the_exports():
    from explorer.figures import OBJECT_COLOR, SUBJECT_COLOR, preview_image

    assert SUBJECT_COLOR == render.SUBJECT_COLOUR == (255, 255, 0)
    assert OBJECT_COLOR == render.OBJECT_COLOUR == (255, 0, 0)
    image = Image.new("RGB", (200, 100), (40, 80, 120))
    subject, obj = (10.0, 10.0, 90.0, 90.0), (110.0, 20.0, 190.0, 80.0)
    browser = preview_image(image, subject, obj, max_size=200)
    export = render.image_with_boxes(image, BoxPair(object=obj, subject=subject))
    assert tuple(browser[10, 50]) == tuple(export[10, 50]) == (255, 255, 0)  # the subject's top edge
    assert tuple(browser[20, 150]) == tuple(export[20, 150]) == (255, 0, 0)  # the object's top edge


def test_the_explorer_and_the_pages_draw_one_colour_bar(tmp_path):
    from explorer.colors import colorbar_image
    from iag.render import share_page

    margin = colours.COLOUR_BAR_MARGIN
    for name, explorer_name in (("paper", "grey-red"), ("viridis", "viridis")):
        bar = colours.colour_bar_image(name, threshold=0.5)
        np.testing.assert_array_equal(colorbar_image(explorer_name, threshold=0.5), bar)
        # Independent: the ramp's ends are the map's colours at 0 and 1, white around it.
        ends = colours.colour_map(np.array([0.0, 1.0]), name)
        np.testing.assert_array_equal(bar[12, [margin, bar.shape[1] - 1 - margin]], ends)
        assert tuple(bar[12, margin - 2]) == (255, 255, 255)
        middle = margin + round(0.5 * (bar.shape[1] - 2 * margin - 1))
        assert tuple(bar[12, middle]) == (0, 0, 0)  # the threshold's mark
    page = share_page.SharePage("t", [share_page.PageCloud(np.eye(3, dtype=np.float32), (0.0, 0.0, 0.0),
                                                           np.zeros(3, np.float32))], [], cmap="viridis")
    share_page.write_page(page, tmp_path / "page")
    written = np.asarray(Image.open(tmp_path / "page" / "colorbar.png").convert("RGB"))
    np.testing.assert_array_equal(written, colours.colour_bar_image("viridis", ticks=(0.0, 0.5, 1.0), width=320, height=44))
    sources = [p for p in [*REPO.joinpath("iag").rglob("*.py"), *REPO.joinpath("explorer").rglob("*.py")]
               if "ImageDraw" in p.read_text() and "linspace(0.0, 1.0" in p.read_text()]
    assert [p.relative_to(REPO).as_posix() for p in sources] == ["iag/render/colours.py"]


def test_no_second_colour_map_in_the_code():
    """Only iag/render/colours.py spells the grey and red of the heatmap as numbers."""
    offenders = []
    for path in sorted([*REPO.joinpath("iag").rglob("*.py"), *REPO.joinpath("explorer").rglob("*.py")]):
        if path.name == "colours.py" and path.parent.name == "render":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Tuple, ast.List)) and len(node.elts) == 3:
                numbers = [e.value for e in node.elts if isinstance(e, ast.Constant) and isinstance(e.value, (int, float))]
                if numbers in ([190, 190, 190], [190.0, 190.0, 190.0]):
                    offenders.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not offenders, offenders


# --------------------------------------------------------------------- PLY


def _read_ply(data: bytes) -> tuple[list[str], np.ndarray]:
    """An independent reader of binary little-endian PLY vertex lists (comments and properties)."""
    header, body = data.split(b"end_header\n", 1)
    lines = header.decode("ascii").splitlines()
    assert lines[:2] == ["ply", "format binary_little_endian 1.0"]
    kinds = {"float": "<f4", "int": "<i4", "uchar": "u1"}
    fields = [(line.split()[2], kinds[line.split()[1]]) for line in lines if line.startswith("property ")]
    count = int(next(line for line in lines if line.startswith("element vertex")).split()[2])
    return lines, np.frombuffer(body, dtype=fields, count=count)


def test_infer_and_export_write_the_same_ply_layout():
    from explorer.panels.export import ply_bytes as export_ply
    from explorer.studies import ShownCell, Study
    from iag.cli.infer import ply_bytes as infer_ply

    rng = np.random.default_rng(2)
    points, heatmap = rng.normal(size=(50, 3)), rng.random(50).astype(np.float32)
    lines, vertex = _read_ply(infer_ply(points, heatmap))
    np.testing.assert_array_equal(vertex["heatmap"], heatmap)
    np.testing.assert_array_equal(np.stack([vertex["x"], vertex["y"], vertex["z"]], 1), points.astype(np.float32))
    assert vertex["red"].max() <= 255 and (vertex["green"] == np.rint(190 * (1 - np.clip(heatmap, 0, 1)))).all()

    cells = tuple(ShownCell(f"c{i}", f"title\n{i}", "", points.astype(np.float32), heatmap, "prediction", None)
                  for i in range(2))
    study = Study("pair", "a\ttitle", "m", cells, None, None, 0.0, 0.0)
    shown = [np.full((50, 3), 7 * i, np.uint8) for i in range(2)]
    lines2, vertex2 = _read_ply(export_ply(study, np.array([[0.0, 0, 0], [2.0, 0, 0]]), shown))
    assert len(vertex2) == 100 and vertex2["cell"].tolist() == [0] * 50 + [1] * 50
    np.testing.assert_allclose(vertex2["x"][50:], points[:, 0].astype(np.float32) + 2.0, rtol=1e-6)
    assert "comment iag-explore pair: a title" in lines2 and "comment cell 1: title 1 (prediction)" in lines2
    # One writer: the same header grammar in both (comments, then the vertex element, x y z red green blue first).
    for header in (lines, lines2):
        body = [line for line in header if not line.startswith("comment")]
        assert body[2] == body[2].split()[0] + " vertex " + body[2].split()[2]
        assert [line.split()[2] for line in body[3:9]] == ["x", "y", "z", "red", "green", "blue"]


# --------------------------------------------------------------------- cloud check


@pytest.mark.parametrize(
    ("points", "words"),
    [(np.zeros((10, 2)), r"\[N, 3\]"), (np.array([["a", "b", "c"]] * 4), "numeric"),
     (np.array([[0, 0, 0], [1, np.inf, 1], [2, 0, 0]]), "NaN or infinite")],
)
def test_one_cloud_check_for_normalising_grounding_and_rendering(points, words):
    from iag.inference import Grounder
    from iag.data.io import normalize_cloud

    grounder = Grounder(iag.IAG(iag.IAGConfig(**SMALL)), "cpu")
    messages = []
    for use in (normalize_cloud, grounder.prepare_cloud, lambda p: render.render_cloud(p, size=16)):
        with pytest.raises(InputError, match=words) as caught:
            use(points)
        messages.append(str(caught.value))
    assert len(set(messages)) == 1, messages


# --------------------------------------------------------------------- PIAD names and folders


def test_piad_names_are_read_in_one_place(tmp_path):
    from explorer.catalog import DatasetCatalog
    from iag.data import piad_dataset, piad_files
    from iag.evaluation import studies

    assert piad_dataset.parse_image_name is piad_files.parse_image_name
    assert studies.image_affordance("Img_Test_Bag_lift_1.jpg") == "lift" == piad_files.parse_image_name("x/Img_Test_Bag_lift_1.json")[1]
    assert studies.image_affordance("Img_Test_Bag_fly_1.jpg") is None
    assert piad_files.cloud_name_class("Point_Train_Chair_12.txt") == "Chair"
    assert piad_files.cloud_name_class("chair.ply") is None
    # A setting folder named for its setting, holding a folder of the other one: both readers take it.
    root = tmp_path / "Seen"
    (root / "Unseen").mkdir(parents=True)
    assert piad_files.find_setting_dir(root, "Seen") == root
    (tmp_path / "Unseen").mkdir()
    with pytest.raises(DatasetError, match="is the Unseen folder"):
        piad_files.find_setting_dir(tmp_path / "Unseen", "Seen")
    # Both the dataset and the explorer's index look folders up through it: the same refusal, word for word.
    with pytest.raises(DatasetError) as from_dataset:
        piad_dataset.PiadDataset(tmp_path / "missing", setting="Seen", split="train")
    with pytest.raises(DatasetError) as from_catalog:
        DatasetCatalog.scan(tmp_path / "missing", "Seen")
    assert str(from_dataset.value) == str(from_catalog.value)


# --------------------------------------------------------------------- neighbour search


def _brute_k_nearest(query: np.ndarray, points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Slow and obvious: float32 coordinate differences, then a stable sort (lower index first on ties)."""
    q, p = query.astype(np.float32), points.astype(np.float32)
    d = q[:, None, :] - p[None, :, :]
    d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]
    order = np.argsort(d2, axis=1, kind="stable")[:, :k]
    return order, np.take_along_axis(d2, order, axis=1)


def test_k_nearest_equals_brute_force_whatever_the_chunk():
    rng = np.random.default_rng(5)
    points = np.round(rng.normal(size=(300, 3)), 1).astype(np.float32)  # rounded: many exact ties
    query = np.concatenate([points[:40], np.round(rng.normal(size=(160, 3)), 1)]).astype(np.float32)
    want_index, want_d2 = _brute_k_nearest(query, points, 5)
    for chunk in (None, 1, 7, 64, 10_000):
        got = ops.k_nearest(torch.from_numpy(query)[None], torch.from_numpy(points)[None], 5, chunk=chunk)
        np.testing.assert_array_equal(got.index[0].numpy(), want_index)
        np.testing.assert_array_equal(got.square_distance[0].numpy(), want_d2)


def test_every_neighbour_search_is_k_nearest():
    from iag.data.io import spread_weights

    rng = np.random.default_rng(6)
    sampled = rng.normal(size=(200, 3)).astype(np.float32)
    points = np.concatenate([sampled[:20], rng.normal(size=(500, 3))]).astype(np.float32)
    want, _ = _brute_k_nearest(points, sampled, 3)
    np.testing.assert_array_equal(spread_weights(sampled, points).index, want)
    fine, coarse = torch.from_numpy(points)[None], torch.from_numpy(sampled)[None]
    np.testing.assert_array_equal(ops.three_nn(fine, coarse).index[0].numpy(), want)
    from iag.render.clouds import _neighbours

    index, dist = _neighbours(points.astype(np.float64), 4)
    self_first, d2 = _brute_k_nearest(points, points, 5)
    np.testing.assert_array_equal(index, self_first[:, 1:])
    np.testing.assert_allclose(dist, np.sqrt(d2[:, 1:].astype(np.float64)), rtol=1e-6)


def test_no_matmul_distances_in_the_library():
    """The rule at the top of iag/network/ops.py: distances from differences, never |a|^2 + |b|^2 - 2ab."""
    for path in sorted(REPO.joinpath("iag").rglob("*.py")):
        text = path.read_text()
        assert "cdist(" not in text, f"{path.relative_to(REPO)} uses cdist"
        if path.name not in ("layers.py", "point_branch.py"):  # there addmm is a linear layer, not a distance
            assert "addmm(" not in text, f"{path.relative_to(REPO)} uses addmm"


# --------------------------------------------------------------------- weights


def test_trunk_weights_go_through_the_checkpoint_readers_checks(tmp_path):
    from iag.network.checkpoint import read_checkpoint
    from iag.train import load_image_weights

    model = iag.IAG(iag.IAGConfig(**SMALL))
    pickled = tmp_path / "trunk.pth"
    # A file that needs more than weights_only to load: refused the same way for both readers.
    torch.save({"state_dict": model.img_encoder.model.state_dict(), "extra": io.BytesIO}, pickled)
    messages = []
    for use in (read_checkpoint, lambda p: load_image_weights(model, str(p))):
        with pytest.raises(CheckpointError, match="refused") as caught:
            use(pickled)
        messages.append(str(caught.value))
    assert messages[0] == messages[1]
    text = tmp_path / "text.pth"
    text.write_text("not torch")
    for use in (read_checkpoint, lambda p: load_image_weights(model, str(p))):
        with pytest.raises(CheckpointError, match="not a PyTorch checkpoint"):
            use(text)


def test_one_mismatch_report_for_the_network_and_the_trunk(tmp_path):
    from iag.network.checkpoint import load_weights
    from iag.train import load_image_weights

    model = iag.IAG(iag.IAGConfig(**SMALL))
    trunk = torchvision.models.mobilenet_v3_small(weights=None).state_dict()
    bad_key = next(k for k in trunk if k.endswith("weight"))
    state = {("module." + k): v for k, v in trunk.items() if k != bad_key}  # saved from DDP, one key lost
    state["module.stray.weight"] = torch.zeros(1)
    path = tmp_path / "trunk.pth"
    torch.save(state, path)
    with pytest.raises(CheckpointError) as trunk_error:
        load_image_weights(model, str(path))
    assert f"1 missing: {bad_key}; 1 unexpected: stray.weight" in str(trunk_error.value)
    full = {("module." + k): v for k, v in model.state_dict().items()}
    lost = next(iter(model.state_dict()))
    del full["module." + lost]
    full["module.stray.weight"] = torch.zeros(1)
    with pytest.raises(CheckpointError) as model_error:
        load_weights(model, full)
    assert f"1 missing: {lost}; 1 unexpected: stray.weight" in str(model_error.value)
