"""The Grounder API and the iag-infer command line, on the real PIAD samples with fresh weights."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

import iag
from iag.cli.infer import heatmap_colours, main
from iag.constants import AFFORDANCES, IMAGENET_MEAN, IMAGENET_STD
from iag.errors import InputError
from iag.inference import Grounder
from iag.data.io import load_image, read_labelme_boxes, read_piad_points

from conftest import SAMPLES
pytestmark = pytest.mark.skipif(not SAMPLES.is_dir(), reason=f"PIAD samples not found at {SAMPLES}")

BAG_IMAGE = SAMPLES / "Img_Test_Bag_lift_1.jpg"
BAG_BOXES = SAMPLES / "Img_Test_Bag_lift_1.json"
BAG_POINTS = SAMPLES / "Point_Test_Bag_1.txt"
CHAIR_POINTS = SAMPLES / "Point_Test_Chair_1.txt"


@pytest.fixture(scope="module")
def grounder() -> Grounder:
    torch.manual_seed(0)
    return Grounder(iag.load_model(None), "cpu")


@pytest.fixture(scope="module")
def bag(grounder):
    image = grounder.prepare_image(load_image(BAG_IMAGE), read_labelme_boxes(BAG_BOXES))
    points = read_piad_points(BAG_POINTS).points
    return image, points, grounder.prepare_cloud(points)


def direct_inputs(points: np.ndarray):
    """The network inputs built by hand from the spec, independently of iag.data.io."""
    from PIL import Image

    pil = Image.open(BAG_IMAGE).convert("RGB").resize((224, 224), Image.BICUBIC)
    pixels = np.asarray(pil, dtype=np.float32) / 255.0
    img = (pixels - np.array(IMAGENET_MEAN, np.float32)) / np.array(IMAGENET_STD, np.float32)
    img = torch.from_numpy(img.transpose(2, 0, 1).copy())[None].float()
    p = points.astype(np.float64)
    p = p - p.mean(axis=0)
    p = p / np.sqrt((p**2).sum(axis=1)).max()
    xyz = torch.from_numpy(p.T.astype(np.float32).copy())[None]
    sub = [122.42176870748301, 43.53741496598639, 355.7551020408164, 599.3197278911565]
    obj = [123.10204081632656, 320.40816326530614, 233.98639455782313, 455.78231292517006]
    sx, sy = 224 / 408, 224 / 612
    scale = lambda b: torch.tensor([[b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy]], dtype=torch.float32)  # noqa: E731
    return img, xyz, scale(sub), scale(obj)


def test_ground_equals_the_network_on_hand_built_inputs(grounder, bag):
    image, points, cloud = bag
    result = grounder.ground(image, cloud)
    img, xyz, sub, obj = direct_inputs(points)
    with torch.inference_mode():
        out = grounder.model(img, xyz, sub, obj)
    assert result.heatmap.shape == (2048,) and result.heatmap.dtype == np.float32
    np.testing.assert_allclose(result.heatmap, out.heatmap[0].numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(result.logits, out.logits[0].numpy(), rtol=0, atol=1e-4)
    np.testing.assert_allclose(result.similarity, out.similarity[0].numpy(), rtol=0, atol=1e-4)
    assert result.similarity.shape == (64, 16)
    np.testing.assert_allclose(result.probabilities, torch.softmax(out.logits[0], 0).numpy(), atol=1e-6)
    assert result.probabilities.sum() == pytest.approx(1.0, abs=1e-5)
    order = np.argsort(-result.probabilities)[:3]
    assert [name for name, _ in result.top] == [AFFORDANCES[k] for k in order]
    assert [p for _, p in result.top] == pytest.approx(result.probabilities[order].tolist())
    assert cloud.spread is None  # 2048 points in file order go to the network as they are
    np.testing.assert_array_equal(result.heatmap, result.network_heatmap)


def test_batched_grounding_equals_one_at_a_time(grounder, bag):
    image, _, cloud = bag
    single = grounder.ground(image, cloud)
    chair_cloud = grounder.prepare_cloud(read_piad_points(CHAIR_POINTS).points)
    other = grounder.prepare_image(load_image(BAG_IMAGE), "120,300,240,460")
    many = grounder.ground_many([image, other, image], cloud)
    assert len(many) == 3
    np.testing.assert_allclose(many[0].heatmap, single.heatmap, atol=1e-5)
    np.testing.assert_allclose(many[2].logits, single.logits, atol=1e-4)
    np.testing.assert_allclose(many[1].heatmap, grounder.ground(other, cloud).heatmap, atol=1e-5)
    clouds = grounder.ground_many_clouds(image, [cloud, chair_cloud])
    np.testing.assert_allclose(clouds[0].heatmap, single.heatmap, atol=1e-5)
    np.testing.assert_allclose(clouds[1].heatmap, grounder.ground(image, chair_cloud).heatmap, atol=1e-5)
    np.testing.assert_allclose(clouds[1].similarity, grounder.ground(image, chair_cloud).similarity, atol=1e-4)


def test_larger_cloud_is_sampled_and_the_heatmap_spread_to_every_point(grounder, bag):
    image, points, _ = bag
    rng = np.random.default_rng(0)
    big = np.concatenate([points, points + rng.normal(scale=0.01, size=points.shape).astype(np.float32)])
    cloud = grounder.prepare_cloud(big)
    result = grounder.ground(image, cloud)
    assert result.heatmap.shape == (4096,) and result.network_heatmap.shape == (2048,)
    assert cloud.index[0] == 0 and len(np.unique(cloud.index)) == 2048
    np.testing.assert_array_equal(result.heatmap[cloud.index], result.network_heatmap)
    # The network saw the sampled points, PIAD-normalised among themselves.
    sampled = big[cloud.index].astype(np.float64)
    centred = sampled - sampled.mean(axis=0)
    expected = centred / np.sqrt((centred**2).sum(axis=1)).max()
    np.testing.assert_allclose(cloud.network_points[0].T.numpy(), expected, atol=1e-6)
    assert result.heatmap.min() >= result.network_heatmap.min() - 1e-6
    assert result.heatmap.max() <= result.network_heatmap.max() + 1e-6


def test_smaller_cloud_is_repeated_and_read_back_on_its_own_points(grounder, bag):
    image, points, _ = bag
    small = points[:700]
    cloud = grounder.prepare_cloud(small)
    np.testing.assert_array_equal(cloud.index, np.arange(2048) % 700)
    result = grounder.ground(image, cloud)
    assert result.heatmap.shape == (700,)
    np.testing.assert_array_equal(result.heatmap, result.network_heatmap[:700])
    # A repeated point gets the same value as its original.
    np.testing.assert_allclose(result.network_heatmap[700:1400], result.network_heatmap[:700], atol=1e-6)


@pytest.mark.parametrize(
    ("points", "words"),
    [
        (np.zeros((2, 3)), "at least 3"),
        (np.zeros((10, 2)), "[N, 3]"),
        (np.array([[0, 0, 0], [1, 1, 1], [np.nan, 0, 0]]), "NaN"),
        (np.array([[0, 0, 0], [1, np.inf, 1], [2, 0, 0]]), "NaN or infinite"),
        (np.array([["a", "b", "c"]] * 4), "numeric"),
    ],
)
def test_bad_clouds(grounder, points, words):
    with pytest.raises(InputError, match=words.replace("[", r"\[").replace("]", r"\]")):
        grounder.prepare_cloud(points)


@pytest.mark.parametrize(
    ("boxes", "words"),
    [("10,10,10,50", "degenerate"), ("50,10,20,40", "degenerate"), ("10,10,900,50", "outside the 408x612 image"),
     ("10,10,50,50;5,5,1,1", "subject box"), ("10,10,50", "box string")],
)
def test_bad_boxes_for_the_image(grounder, boxes, words):
    with pytest.raises(InputError, match=words):
        grounder.prepare_image(load_image(BAG_IMAGE), boxes)


def test_grounder_checks_its_arguments(grounder, bag):
    image, _, cloud = bag
    with pytest.raises(InputError, match="model"):
        Grounder(object())
    with pytest.raises(InputError, match="PreparedCloud"):
        grounder.ground(image, np.zeros((2048, 3)))
    with pytest.raises(InputError, match="PreparedImage"):
        grounder.ground_many(["not an image"], cloud)


# ---------------------------------------------------------------- command line


def test_heatmap_colours_run_from_grey_to_red():
    colours = heatmap_colours(np.array([0.0, 1.0, 0.2, -0.5, 1.5]))
    assert colours.dtype == np.uint8
    assert colours[0].tolist() == [190, 190, 190]
    assert colours[1].tolist() == [255, 0, 0]
    assert colours[2].tolist() == [203, 152, 152]  # 190 + 0.2 * 65, 190 - 0.2 * 190
    assert colours[3].tolist() == [190, 190, 190] and colours[4].tolist() == [255, 0, 0]


def test_cli_end_to_end_on_the_bag_sample(tmp_path, capsys):
    npz, ply = tmp_path / "out" / "bag.npz", tmp_path / "bag.ply"
    code = main(
        ["--random-weights", "--image", str(BAG_IMAGE), "--boxes", str(BAG_BOXES), "--points", str(BAG_POINTS),
         "--out", str(npz), "--out", str(ply)]
    )
    printed = capsys.readouterr()
    assert code == 0, printed.err
    data = np.load(npz)
    piad = read_piad_points(BAG_POINTS)
    np.testing.assert_array_equal(data["points"], piad.points)
    assert data["heatmap"].shape == (2048,) and data["logits"].shape == (17,) and data["similarity"].shape == (64, 16)
    assert ((data["heatmap"] > 0) & (data["heatmap"] < 1)).all()
    assert data["affordances"].tolist() == list(AFFORDANCES)
    # The printed top 3 are the three most probable affordances of the saved logits.
    probs = torch.softmax(torch.from_numpy(data["logits"]), 0).numpy()
    top = np.argsort(-probs)[:3]
    lines = printed.out.splitlines()
    among = lines.index("among a Bag's affordances (the point file; renormalised over them):")
    rows = [line.split() for line in lines[:among] if line.startswith("  ")]
    assert [r[0] for r in rows] == [AFFORDANCES[k] for k in top]
    assert [float(r[1]) for r in rows] == pytest.approx(probs[top].tolist(), abs=6e-4)
    # Then the point file's class, Bag: its four affordances by a softmax over their own logits.
    bag = [AFFORDANCES.index(name) for name in ("contain", "open", "grasp", "lift")]
    own = torch.softmax(torch.from_numpy(data["logits"][bag]), 0).numpy()
    rows = [line.split() for line in lines[among + 1 :] if line.startswith("  ")]
    assert [r[0] for r in rows] == [AFFORDANCES[bag[k]] for k in np.argsort(-own)]
    assert [float(r[1]) for r in rows] == pytest.approx(np.sort(own)[::-1].tolist(), abs=6e-4)
    # The PLY, read by trimesh: the same points, coloured by the formula from the saved heatmap.
    cloud = trimesh.load(ply)
    np.testing.assert_array_equal(np.asarray(cloud.vertices, dtype=np.float32), piad.points)
    h = data["heatmap"].astype(np.float64)
    expected = np.stack([190 + 65 * h, 190 - 190 * h, 190 - 190 * h], axis=1)
    np.testing.assert_array_equal(np.asarray(cloud.colors)[:, :3], np.rint(expected).astype(np.uint8))
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes leave no temporary files


def test_cli_prints_the_top_with_the_photo_and_hidden(tmp_path, capsys, grounder):
    """One line: the top 3 with the photo and with a flat grey image of its size under the same boxes, grounded by hand."""
    from PIL import Image

    out = tmp_path / "bag.npz"
    torch.manual_seed(0)  # the fixture's fresh weights, so the network is the one grounded by hand below
    code = main(["--random-weights", "--image", str(BAG_IMAGE), "--boxes", str(BAG_BOXES), "--points", str(BAG_POINTS),
                 "--out", str(out)])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    line = next(line for line in printed.out.splitlines() if line.startswith("with the photo: "))
    shown, hidden = line.removeprefix("with the photo: ").split(" | photo hidden (grey, same boxes): ")
    hidden, verdict = hidden.rsplit(" (", 1)

    def parsed(text):
        return [(name, float(p)) for name, p in (item.split() for item in text.split(", "))]

    probs = torch.softmax(torch.from_numpy(np.load(out)["logits"]), 0).numpy()
    top = np.argsort(-probs)[:3]
    assert [n for n, _ in parsed(shown)] == [AFFORDANCES[k] for k in top]
    assert [p for _, p in parsed(shown)] == pytest.approx(probs[top].tolist(), abs=6e-4)
    # Hidden: a grey picture of the photo's size (128, 128, 128), its boxes, through the same weights.
    image = load_image(BAG_IMAGE)
    grey = Image.new("RGB", image.size, (128, 128, 128))
    boxes = read_labelme_boxes(BAG_BOXES)
    by_hand = grounder.ground(grounder.prepare_image(grey, boxes), grounder.prepare_cloud(read_piad_points(BAG_POINTS).points))
    assert [n for n, _ in parsed(hidden)] == [n for n, _ in by_hand.top]
    assert [p for _, p in parsed(hidden)] == pytest.approx([p for _, p in by_hand.top], abs=6e-4)
    same = by_hand.top[0][0] == AFFORDANCES[top[0]]
    assert verdict == ("the same top-1 without the photo)" if same else "the photo changed the top-1)")


def test_cli_mesh_and_box_string(tmp_path, capsys):
    mesh = tmp_path / "box.obj"
    trimesh.creation.box(extents=(1.0, 2.0, 0.5)).export(mesh)
    out = tmp_path / "mesh.npz"
    code = main(
        ["--random-weights", "--image", str(BAG_IMAGE), "--boxes", "123,320,234,456;122,43,356,599",
         "--points", str(mesh), "--mesh-samples", "500", "--out", str(out)]
    )
    assert code == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    data = np.load(out)
    assert data["points"].shape == (500, 3) and data["heatmap"].shape == (500,)
    assert (np.abs(data["points"]) <= np.array([0.5, 1.0, 0.25]) + 1e-5).all()
    assert "among" not in printed  # a mesh names no class


def test_cli_object_names_the_class_to_rank_among(tmp_path, capsys):
    """--object overrides the point file's class; the printed ranking is the renormalised one."""
    out = tmp_path / "o.npz"
    code = main(["--random-weights", "--image", str(BAG_IMAGE), "--boxes", str(BAG_BOXES), "--points", str(BAG_POINTS),
                 "--object", "Chair", "--out", str(out)])
    printed = capsys.readouterr().out.splitlines()
    assert code == 0
    among = printed.index("among a Chair's affordances (--object; renormalised over them):")
    rows = dict(line.split() for line in printed[among + 1 :] if line.startswith("  "))
    logits = np.load(out)["logits"].astype(np.float64)
    sit, move = logits[AFFORDANCES.index("sit")], logits[AFFORDANCES.index("move")]
    assert set(rows) == {"sit", "move"}
    assert float(rows["sit"]) == pytest.approx(1 / (1 + np.exp(move - sit)), abs=6e-4)
    code = main(["--random-weights", "--image", str(BAG_IMAGE), "--boxes", str(BAG_BOXES), "--points", str(BAG_POINTS),
                 "--object", "Chiar", "--out", str(tmp_path / "p.npz")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: --object: ") and "'Chiar'" in err and "Traceback" not in err
    assert not (tmp_path / "p.npz").exists()


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("--boxes", "1,2,3", "box string"),
        ("--boxes", "50,50,10,10", "degenerate"),
        ("--image", "{bag_points}", "not an image"),
        ("--points", "{tmp}/cloud.txt", "line 1: 'Chair' is not a number"),
        ("--out", "{tmp}/result.csv", "expected a .npz or .ply"),
        ("--out", "{tmp}/folder.npz", "is a folder"),
        ("--out", "{tmp}/cloud.txt/o.npz", "cannot write output here"),
        ("--checkpoint", "{tmp}/missing.pt", "no such checkpoint"),
        ("--checkpoint", "{bag_points}", f"{BAG_POINTS}: "),  # a foreign file
    ],
)
def test_cli_bad_input_exits_2_without_traceback(tmp_path, capsys, key, value, words):
    (tmp_path / "cloud.txt").write_text("Chair 1 2 3\n")
    (tmp_path / "folder.npz").mkdir()
    args = {"--image": str(BAG_IMAGE), "--boxes": str(BAG_BOXES), "--points": str(BAG_POINTS), "--out": str(tmp_path / "o.npz")}
    args[key] = value.format(tmp=tmp_path, bag_points=BAG_POINTS)
    argv = [] if key == "--checkpoint" else ["--random-weights"]
    for name, arg in args.items():
        argv += [name, arg]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error: ") and words in err and "Traceback" not in err
    assert not (tmp_path / "o.npz").exists()


def test_cli_checks_the_output_folder_before_any_work(tmp_path, capsys, monkeypatch):
    import iag

    def must_not_run(*args, **kwargs):
        raise AssertionError("the model was loaded before the output folder was checked")

    monkeypatch.setattr(iag, "load_model", must_not_run)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    code = main(["--random-weights", "--image", str(BAG_IMAGE), "--boxes", str(BAG_BOXES), "--points", str(BAG_POINTS),
                 "--out", str(blocker / "result.npz")])
    assert code == 2 and "cannot write output here" in capsys.readouterr().err


def test_cli_requires_a_checkpoint_or_random_weights(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--image", str(BAG_IMAGE), "--boxes", "1,2,3,4", "--points", str(BAG_POINTS), "--out", "x.npz"])
    assert info.value.code == 2
    assert "--checkpoint" in capsys.readouterr().err


def test_cli_error_in_a_subprocess(tmp_path):
    bad = tmp_path / "Point_Bad.txt"
    bad.write_text("abc Bag 0 0 0 " + " ".join(["0"] * 17) + "\nabc Bag 0 0 0 1\n")
    proc = subprocess.run(
        [sys.executable, "-m", "iag.cli.infer", "--random-weights", "--image", str(BAG_IMAGE), "--boxes", str(BAG_BOXES),
         "--points", str(bad), "--out", str(tmp_path / "o.ply")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"error: {bad}, line 2: expected 22 space-separated tokens (SHAPE_ID CLASS x y z and 17 labels), got 6"
    assert "Traceback" not in proc.stderr and proc.stdout == ""

