"""Up axis: the z-up to y-up turn, its inverse, the cloud reader's ``up=``, and ``--up`` on the command lines."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image

import iag
from iag.errors import InputError
from iag.inference import Grounder
from iag.data.io import BoxPair, read_cloud, read_cloud_with_labels
from iag.network.model import IAG, IAGConfig
from iag.data.orientation import check_rotation, check_up, from_y_up, rotate_points, to_y_up, up_to_y_rotation

SMALL_CONFIG = IAGConfig(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125)


def rotation_about_x(angle: float) -> np.ndarray:
    """The right-handed rotation by ``angle`` about +x, from the textbook formula."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def turned_by_hand(points: np.ndarray) -> np.ndarray:
    """(x, y, z) -> (x, z, -y), written out column by column."""
    out = np.empty_like(points)
    out[:, 0] = points[:, 0]
    out[:, 1] = points[:, 2]
    out[:, 2] = -points[:, 1]
    return out


def z_up_mug() -> trimesh.Trimesh:
    """An asymmetric z-up object: a tall body on the z axis with a handle on the +x side, low down."""
    body = trimesh.creation.cylinder(radius=0.4, height=1.2, sections=24)  # along z, centred at 0
    handle = trimesh.creation.box(extents=(0.3, 0.1, 0.35))
    handle.apply_translation((0.55, 0.0, -0.25))
    return trimesh.util.concatenate([body, handle])


# --------------------------------------------------------------------- the turn


def test_z_up_turn_is_a_quarter_turn_about_x_sending_z_to_y():
    rotation = up_to_y_rotation("z")
    np.testing.assert_allclose(rotation, rotation_about_x(-math.pi / 2), atol=1e-15)
    np.testing.assert_array_equal(rotation @ [0, 0, 1], [0, 1, 0])  # up becomes up
    np.testing.assert_array_equal(rotation @ [0, 1, 0], [0, 0, -1])  # z-up's forward (+y) goes to -z
    np.testing.assert_array_equal(rotation @ [1, 0, 0], [1, 0, 0])
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_array_equal(up_to_y_rotation("y"), np.eye(3))
    # The same turn as trimesh's rotation matrix (Blender's glTF exporter applies this one).
    np.testing.assert_allclose(trimesh.transformations.rotation_matrix(-math.pi / 2, (1, 0, 0))[:3, :3], rotation, atol=1e-15)


def test_to_y_up_is_the_matrix_and_exact():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(100, 3)).astype(np.float32) * 1e3
    turned = to_y_up(points, "z")
    np.testing.assert_array_equal(turned, turned_by_hand(points))  # bit for bit
    np.testing.assert_allclose(turned, points.astype(np.float64) @ up_to_y_rotation("z").T, rtol=1e-7)
    assert turned.dtype == np.float32
    same = to_y_up(points, "y")
    np.testing.assert_array_equal(same, points)
    assert same is not points  # a copy: the caller's array is never shared


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 40), st.just(3)), elements=st.floats(-1e30, 1e30)))
def test_the_turn_round_trips_both_ways(points):
    np.testing.assert_array_equal(from_y_up(to_y_up(points, "z"), "z"), points)
    np.testing.assert_array_equal(to_y_up(from_y_up(points, "z"), "z"), points)
    np.testing.assert_array_equal(from_y_up(to_y_up(points, "y"), "y"), points)
    # Four quarter turns are the identity.
    turned = points
    for _ in range(4):
        turned = to_y_up(turned, "z")
    np.testing.assert_array_equal(turned, points)


@pytest.mark.parametrize("bad", ["x", "Z", "-z", "+y", "", None, 1, ("y",)])
def test_bad_up_values_are_clear_errors(bad):
    with pytest.raises(InputError, match=r"not an up axis, expected one of 'y', 'z'"):
        check_up(bad, "--up")
    with pytest.raises(InputError, match="up"):
        to_y_up(np.zeros((3, 3)), bad)
    with pytest.raises(InputError, match="up"):
        up_to_y_rotation(bad)


def test_the_turn_checks_its_points():
    with pytest.raises(InputError, match=r"\[N, 3\]"):
        to_y_up(np.zeros((4, 2)), "z")
    with pytest.raises(InputError, match="numbers"):
        from_y_up(np.array([["a", "b", "c"]]), "z")


# --------------------------------------------------------------------- any rotation


def test_rotate_points_turns_about_the_origin():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(50, 3)).astype(np.float32)
    rotation = rotation_about_x(0.3)
    turned = rotate_points(points, rotation)
    expected = np.stack([points[:, 0], math.cos(0.3) * points[:, 1] - math.sin(0.3) * points[:, 2],
                         math.sin(0.3) * points[:, 1] + math.cos(0.3) * points[:, 2]], axis=1)
    np.testing.assert_allclose(turned, expected, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(turned, axis=1), np.linalg.norm(points, axis=1), rtol=1e-6)


def test_a_rotation_to_non_finite_points_is_refused_and_changes_nothing():
    near_max = np.float32(3.0e38)
    points = np.array([[0.0, near_max, near_max], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], dtype=np.float32)
    before = points.copy()
    quarter_eighth = rotation_about_x(math.pi / 4)  # (0, 3e38, 3e38) -> (0, 0, 4.2e38): beyond float32
    with pytest.raises(InputError, match="point 0.*not a finite float32 point; the rotation is refused"):
        rotate_points(points, quarter_eighth)
    np.testing.assert_array_equal(points, before)
    # The same cloud turned a quarter stays in range and is accepted.
    np.testing.assert_allclose(rotate_points(points, up_to_y_rotation("z"))[0], [0.0, near_max, -near_max], rtol=1e-6)


@pytest.mark.parametrize(
    "matrix, words",
    [
        (np.diag([1.0, 1.0, -1.0]), "not a rotation"),  # a mirror
        (2.0 * np.eye(3), "not a rotation"),
        (np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "not a rotation"),
        (np.full((3, 3), np.nan), "NaN or infinite"),
        (np.eye(4), r"\[3, 3\]"),
    ],
)
def test_what_is_not_a_rotation_is_refused(matrix, words):
    with pytest.raises(InputError, match=words):
        check_rotation(matrix)
    with pytest.raises(InputError, match=words):
        rotate_points(np.zeros((3, 3)), matrix)


# --------------------------------------------------------------------- the reader


@pytest.fixture(scope="module")
def mug_files(tmp_path_factory):
    """The same mug as a z-up file and as the y-up file turned by hand, in two formats."""
    folder = tmp_path_factory.mktemp("mugs")
    mug = z_up_mug()
    upright = mug.copy()
    upright.vertices = turned_by_hand(np.asarray(mug.vertices))
    files = {}
    for suffix in (".ply", ".obj"):
        files["z", suffix] = folder / f"mug_z{suffix}"
        files["y", suffix] = folder / f"mug_y{suffix}"
        mug.export(files["z", suffix])
        upright.export(files["y", suffix])
    np.save(folder / "mug_z.npy", np.asarray(mug.vertices))
    np.save(folder / "mug_y.npy", np.asarray(upright.vertices))
    files["z", ".npy"], files["y", ".npy"] = folder / "mug_z.npy", folder / "mug_y.npy"
    return files


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".npy"])
def test_a_z_up_file_read_with_up_z_is_the_hand_turned_file(mug_files, suffix):
    z_up = read_cloud(mug_files["z", suffix], up="z")
    by_hand = read_cloud(mug_files["y", suffix], up="y")
    np.testing.assert_allclose(z_up, by_hand, atol=1e-6)
    # Read as y-up, the mug lies on its side: its long axis is z, not y.
    lying = read_cloud(mug_files["z", suffix])
    assert np.ptp(lying[:, 2]) > 1.1 and np.ptp(lying[:, 1]) < 1.0
    assert np.ptp(z_up[:, 1]) > 1.1 and np.ptp(z_up[:, 2]) < 1.0
    # The handle, low on the z-up mug, is low on the turned one.
    handle = z_up[:, 0] > 0.45
    assert handle.any() and z_up[handle, 1].mean() < -0.1


def test_up_keeps_a_piad_files_labels(tmp_path):
    rng = np.random.default_rng(2)
    points = rng.normal(size=(30, 3))
    labels = rng.uniform(size=(30, 17))
    lines = [" ".join(["s1", "Mug", *(f"{v:.6f}" for v in row)]) for row in np.hstack([points, labels])]
    path = tmp_path / "Point_Test_Mug_1.txt"
    path.write_text("\n".join(lines) + "\n")
    plain = read_cloud_with_labels(path)
    turned = read_cloud_with_labels(path, up="z")
    np.testing.assert_array_equal(turned.points, turned_by_hand(plain.points))
    np.testing.assert_array_equal(turned.labels, plain.labels)
    assert turned.object_class == "Mug"


def test_the_reader_refuses_a_bad_up_before_reading(tmp_path):
    with pytest.raises(InputError, match="up: 'x' is not an up axis"):
        read_cloud(tmp_path / "does-not-exist.ply", up="x")


@pytest.fixture(scope="module")
def small_model() -> IAG:
    torch.manual_seed(0)
    model = IAG(SMALL_CONFIG)
    with torch.no_grad():
        for parameter in model.parameters():
            if parameter.dim() >= 2:
                torch.nn.init.kaiming_normal_(parameter)
    return model.eval()


def _picture() -> tuple[Image.Image, BoxPair]:
    rng = np.random.default_rng(3)
    picture = Image.fromarray(rng.integers(0, 255, size=(96, 128, 3), dtype=np.uint8))
    return picture, BoxPair(object=(20.0, 10.0, 110.0, 90.0), subject=(5.0, 5.0, 60.0, 80.0))


@pytest.mark.parametrize("mesh_samples", [2048, 3000])  # the network's points as they are, and sampled down
def test_the_z_up_file_grounds_as_the_hand_turned_one(mug_files, small_model, mesh_samples):
    grounder = Grounder(small_model, "cpu")
    picture, boxes = _picture()
    image = grounder.prepare_image(picture, boxes)

    def heatmap(path, up):
        points = read_cloud(path, up=up, mesh_samples=mesh_samples)
        return grounder.ground(image, grounder.prepare_cloud(points)).heatmap

    z_up = heatmap(mug_files["z", ".ply"], "z")
    by_hand = heatmap(mug_files["y", ".ply"], "y")
    lying = heatmap(mug_files["z", ".ply"], "y")
    assert z_up.shape == (mesh_samples,)
    np.testing.assert_allclose(z_up, by_hand, atol=1e-5)
    # The network is not rotation invariant: the lying mug grounds differently.
    assert np.abs(lying - by_hand).max() > 1e-2


# --------------------------------------------------------------------- command lines


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, small_model):
    path = tmp_path_factory.mktemp("model") / "small.pt"
    iag.save_checkpoint(path, small_model)
    return path


@pytest.fixture(scope="module")
def photo(tmp_path_factory):
    path = tmp_path_factory.mktemp("photo") / "photo.png"
    _picture()[0].save(path)
    return path


def test_iag_infer_up_z_equals_the_hand_turned_file(mug_files, checkpoint, photo, tmp_path, capsys):
    from iag.cli.infer import main

    outputs = {}
    for name, path, up in (("z", mug_files["z", ".obj"], "z"), ("y", mug_files["y", ".obj"], None)):
        out = tmp_path / f"{name}.npz"
        argv = ["--checkpoint", str(checkpoint), "--image", str(photo), "--boxes", "20,10,110,90;5,5,60,80",
                "--points", str(path), "--out", str(out)]
        if up is not None:
            argv += ["--up", up]
        assert main(argv) == 0, capsys.readouterr().err
        outputs[name] = np.load(out)
    np.testing.assert_allclose(outputs["z"]["points"], outputs["y"]["points"], atol=1e-6)
    np.testing.assert_allclose(outputs["z"]["heatmap"], outputs["y"]["heatmap"], atol=1e-5)
    np.testing.assert_allclose(outputs["z"]["logits"], outputs["y"]["logits"], atol=1e-4)


@pytest.mark.parametrize("command", ["infer", "render-image-clouds", "render-cloud-images"])
def test_up_x_is_a_usage_error(command, capsys, tmp_path):
    if command == "infer":
        from iag.cli.infer import main

        argv = ["--random-weights", "--image", "a.png", "--boxes", "1,2,3,4", "--points", "c.ply", "--out", "o.npz"]
    else:
        from iag.cli.render import main

        mode = command.removeprefix("render-")
        argv = [mode, "--checkpoint", "m.pt", "--out", "f.png"]
        argv += ["--image", "a.png", "--clouds", "c.ply"] if mode == "image-clouds" else ["--cloud", "c.ply", "--images", "a.png"]
    with pytest.raises(SystemExit) as info:
        main([*argv, "--up", "x"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "argument --up: invalid choice: 'x'" in err and "'y', 'z'" in err
    assert "Traceback" not in err


def test_iag_render_reads_clouds_with_up(mug_files, checkpoint, photo, tmp_path, capsys, monkeypatch):
    from iag.cli import render as render_cli
    from iag.evaluation import studies

    seen = []
    original = studies.one_image_many_clouds

    def spy(model, image, boxes, clouds, **kwargs):
        seen.append([np.asarray(c.points) for c in clouds])
        return original(model, image, boxes, clouds, **kwargs)

    monkeypatch.setattr(studies, "one_image_many_clouds", spy)
    out = tmp_path / "fig.png"
    code = render_cli.main(["image-clouds", "--checkpoint", str(checkpoint), "--image", str(photo),
                            "--boxes", "20,10,110,90", "--clouds", str(mug_files["z", ".ply"]), "--up", "z",
                            "--panel-size", "48", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    assert out.is_file()
    np.testing.assert_allclose(seen[0][0], read_cloud(mug_files["y", ".ply"]), atol=1e-6)
    code = render_cli.main(["cloud-images", "--checkpoint", str(checkpoint), "--cloud", str(mug_files["z", ".ply"]),
                            "--up", "z", "--images", str(photo), "--boxes", "20,10,110,90", "--panel-size", "48",
                            "--out", str(tmp_path / "fig2.png")])
    assert code == 0, capsys.readouterr().err
