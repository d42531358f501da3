"""iag.render (colours, depth order, solidity, grids, atomic output) and the iag-render command line."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from iag import render
from iag.errors import InputError, OutputError
from iag.data.io import BoxPair

from conftest import SAMPLES
needs_samples = pytest.mark.skipif(not SAMPLES.is_dir(), reason=f"PIAD samples not found at {SAMPLES}")

GREY, RED, WHITE = (190, 190, 190), (255, 0, 0), (255, 255, 255)


pytestmark = pytest.mark.usefixtures("one_thread")


def sphere(n: int = 2048) -> np.ndarray:
    """Evenly spread points on the unit sphere (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.stack([r * np.cos(phi), z, r * np.sin(phi)], axis=1)


# --------------------------------------------------------------------- colours


def test_paper_colour_map_runs_from_grey_to_red():
    colours = render.colour_map(np.array([0.0, 1.0, 0.5, -3.0, 7.0]))
    assert colours.dtype == np.uint8
    assert tuple(colours[0]) == GREY
    assert tuple(colours[1]) == RED
    assert tuple(colours[2]) == (222, 95, 95)  # round(190 + 65 / 2), round(190 / 2)
    assert tuple(colours[3]) == GREY and tuple(colours[4]) == RED  # clipped
    assert tuple(render.colour_map(np.array([5.0]), vmin=0, vmax=10)[0]) == (222, 95, 95)


def test_viridis_and_bad_colour_maps():
    from matplotlib import colormaps

    ends = render.colour_map(np.array([0.0, 1.0]), "viridis")
    expected = np.rint(colormaps["viridis"]([0.0, 1.0])[:, :3] * 255)
    np.testing.assert_array_equal(ends, expected)
    with pytest.raises(InputError, match="cmap"):
        render.colour_map(np.zeros(3), "jet")
    with pytest.raises(InputError, match="vmin"):
        render.colour_map(np.zeros(3), vmin=1, vmax=1)


# --------------------------------------------------------------------- clouds


def flat(points, values, **kwargs) -> np.ndarray:
    return render.render_cloud(points, values, shading=False, supersample=1, **kwargs)


def test_nearer_disc_covers_the_one_behind():
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]])  # the second nearer a camera on +z
    values = np.array([1.0, 0.0])  # far red, near grey
    front = flat(points, values, view=(0, 0), size=41, point_radius=0.1)
    assert tuple(front[20, 20]) == GREY
    assert not (front == np.array(RED)).all(axis=2).any()  # the red disc is hidden entirely
    # From behind, the red disc is the nearer one.
    back = flat(points, values, view=(0, 180), size=41, point_radius=0.1)
    assert tuple(back[20, 20]) == RED
    # The input order does not matter, only depth.
    np.testing.assert_array_equal(flat(points[::-1], values[::-1], view=(0, 0), size=41, point_radius=0.1), front)


def test_partly_overlapping_discs_show_the_near_one_in_the_overlap():
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.3]])  # near one shifted right by half a diameter
    image = flat(points, np.array([1.0, 0.0]), view=(0, 0), size=(60, 30), point_radius=0.1)
    row = image[15]
    red = np.flatnonzero((row == np.array(RED)).all(axis=1))
    grey = np.flatnonzero((row == np.array(GREY)).all(axis=1))
    assert red.size and grey.size
    assert red.max() < grey.min()  # the far (red) disc shows only left of the near one
    assert grey.max() - grey.min() > red.max() - red.min()  # the near disc is whole, the far one cut


def test_white_background_and_other_backgrounds():
    points = sphere(200) * 0.5
    image = render.render_cloud(points, np.zeros(200), size=(80, 60))
    assert image.shape == (60, 80, 3) and image.dtype == np.uint8
    for corner in (image[0, 0], image[0, -1], image[-1, 0], image[-1, -1]):
        assert tuple(corner) == WHITE
    assert tuple(render.render_cloud(points, None, size=40, background="black")[0, 0]) == (0, 0, 0)
    assert tuple(render.render_cloud(points, None, size=40, background=(10, 20, 30))[0, 0]) == (10, 20, 30)


def test_a_2048_point_cloud_reads_as_a_solid_object():
    image = flat(sphere(), np.zeros(2048), view=(20, -45), size=200)
    covered = ~(image == 255).all(axis=2)
    ys, xs = np.nonzero(covered)
    cy, cx = (ys.min() + ys.max()) / 2, (xs.min() + xs.max()) / 2
    radius = (ys.max() - ys.min()) / 2
    yy, xx = np.mgrid[: image.shape[0], : image.shape[1]]
    inner = (yy - cy) ** 2 + (xx - cx) ** 2 < (0.95 * radius) ** 2
    assert covered[inner].mean() > 0.995  # no holes to see through
    assert (image[covered] == np.array(GREY)).all()  # flat colours are exactly the colour map's


def test_shading_lights_the_upper_left_and_darkens_the_far_side():
    image = render.render_cloud(sphere(), np.zeros(2048), view=(0, 0), size=120).astype(float)
    covered = ~(image == 255).all(axis=2)
    lum = image.mean(axis=2)
    upper_left = lum[20:50, 20:50][covered[20:50, 20:50]].mean()
    lower_right = lum[70:100, 70:100][covered[70:100, 70:100]].mean()
    assert upper_left > lower_right + 10
    assert image[covered].max() <= 255 and lum[covered].min() > 40  # shaded, never black


def test_render_cloud_checks_its_inputs():
    points = sphere(50)
    with pytest.raises(InputError, match="values"):
        render.render_cloud(points, np.zeros(49))
    with pytest.raises(InputError, match="points"):
        render.render_cloud(np.zeros((5, 2)), np.zeros(5))
    with pytest.raises(InputError, match="NaN"):
        render.render_cloud(np.full((5, 3), np.nan), np.zeros(5))
    with pytest.raises(InputError, match="elevation"):
        render.render_cloud(points, None, view=(90, 0))
    with pytest.raises(InputError, match="background"):
        render.render_cloud(points, None, background="notacolour")
    with pytest.raises(InputError, match="size"):
        render.render_cloud(points, None, size=2)
    assert render.parse_view("15, -30") == (15.0, -30.0)
    with pytest.raises(InputError, match="ELEV,AZIM"):
        render.parse_view("15")


def test_z_up_clouds_stand_upright():
    # A tall thin column along z: with up="z" it is taller than wide on screen.
    rng = np.random.default_rng(0)
    column = np.column_stack([rng.uniform(-0.1, 0.1, 500), rng.uniform(-0.1, 0.1, 500), rng.uniform(-1, 1, 500)])
    covered = ~(flat(column, np.zeros(500), up="z", view=(0, 0), size=100) == 255).all(axis=2)
    ys, xs = np.nonzero(covered)
    assert np.ptp(ys) > 3 * np.ptp(xs)


# --------------------------------------------------------------------- images


def test_image_with_boxes_draws_subject_yellow_and_object_red():
    image = Image.new("RGB", (200, 100), (40, 80, 120))
    boxes = BoxPair(object=(110.0, 20.0, 190.0, 80.0), subject=(10.0, 10.0, 90.0, 90.0))
    out = render.image_with_boxes(image, boxes)
    assert out.shape == (100, 200, 3)
    assert tuple(out[10, 50]) == (255, 255, 0)  # subject's top edge
    assert tuple(out[20, 150]) == (255, 0, 0)  # object's top edge
    assert tuple(out[50, 50]) == (40, 80, 120)  # inside, untouched
    half = render.image_with_boxes(image, boxes, size=100)
    assert half.shape == (50, 100, 3)
    assert tuple(half[10, 75]) == (255, 0, 0)  # the object's top edge at half scale
    assert tuple(render.image_with_boxes(image, BoxPair((10.0, 10.0, 50.0, 50.0)))[10, 30]) == (255, 0, 0)
    with pytest.raises(InputError, match="boxes"):
        render.image_with_boxes(image, (1, 2, 3, 4))


# --------------------------------------------------------------------- grids


def panel_colour(r: int, c: int) -> tuple[int, int, int]:
    """Distinct colours unlike white, black text and the grey-to-red bar (G != B, R small)."""
    return (10 + 20 * r, 40 + 30 * c, 250 - 15 * c - 5 * r)


def solid(colour, shape=(30, 30)) -> np.ndarray:
    out = np.empty((*shape, 3), np.uint8)
    out[:] = colour
    return out


def panel_boxes(image: np.ndarray, rows: int, cols: int) -> dict[tuple[int, int], tuple[int, int, int, int, int]]:
    boxes = {}
    for r in range(rows):
        for c in range(cols):
            mask = (image == np.array(panel_colour(r, c))).all(axis=2)
            ys, xs = np.nonzero(mask)
            assert ys.size, f"panel {r},{c} not found"
            boxes[(r, c)] = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1, int(mask.sum()))
    return boxes


def check_grid(image: np.ndarray, rows: int, cols: int, size: int) -> None:
    boxes = panel_boxes(image, rows, cols)
    for (r, c), (x1, y1, x2, y2, count) in boxes.items():
        assert (x2 - x1, y2 - y1) == (size, size), f"panel {r},{c} is {x2 - x1}x{y2 - y1}"
        assert count == size * size  # filled whole, nothing drawn over it
        assert boxes[(r, 0)][1] == y1  # rows aligned
        assert boxes[(0, c)][0] == x1  # columns aligned
        if c:
            assert x1 > boxes[(r, c - 1)][2]  # left to right, not overlapping
        if r:
            assert y1 > boxes[(r - 1, c)][3]  # top to bottom


@pytest.mark.parametrize("rows, cols", [(1, 1), (2, 3), (4, 6)])
def test_grid_has_the_requested_panels_in_the_saved_png(tmp_path, rows, cols):
    panels = [[solid(panel_colour(r, c)) for c in range(cols)] for r in range(rows)]
    figure = render.render_grid(
        panels, row_titles=[f"row {r}" for r in range(rows)], column_titles=[f"col {c}" for c in range(cols)],
        panel_size=48, dpi=100,
    )
    path = render.save_figure(figure, tmp_path / "grid.png")
    image = np.asarray(Image.open(path).convert("RGB"))
    assert image.shape[:2][::-1] == figure.canvas.get_width_height()
    check_grid(image, rows, cols, 48)
    assert tuple(image[1, 1]) == WHITE
    # The colour bar runs from the paper's grey (bottom) to red (top), right of the panels.
    right = image[:, boxes_right(image, rows, cols) :].astype(int)
    reddish = np.argwhere(np.abs(right - RED).sum(axis=2) < 45)
    greyish = np.argwhere(np.abs(right - GREY).sum(axis=2) < 45)
    assert reddish.size and greyish.size
    assert reddish[:, 0].mean() < greyish[:, 0].mean()  # red at the top


def boxes_right(image, rows, cols) -> int:
    return max(b[2] for b in panel_boxes(image, rows, cols).values())


def test_render_columns_wraps_samples_into_bands_with_a_lead_column(tmp_path):
    # 5 samples of 2 panels, 2 per band -> 3 bands of 2 rows; the lead column makes 3 columns.
    samples = [[f"s{j}p{k}" for k in range(2)] for j in range(5)]
    colour_of = {}
    columns = []
    for j, sample in enumerate(samples):
        band, c = divmod(j, 2)
        column = []
        for k in range(2):
            colour_of[(band * 2 + k, c + 1)] = panel_colour(band * 2 + k, c + 1)
            column.append(solid(panel_colour(band * 2 + k, c + 1)))
        columns.append(column)
    lead = [solid(panel_colour(0, 0)), None]
    figure = render.render_columns(columns, row_titles=["Image", "Pred"], column_titles=list("abcde"), cols=2,
                                   lead=lead, lead_title="Input", panel_size=32, colorbar=False)
    image = figure_image(figure, tmp_path)
    boxes = {}
    for key, colour in {**colour_of, (0, 0): panel_colour(0, 0)}.items():
        mask = (image == np.array(colour)).all(axis=2)
        ys, xs = np.nonzero(mask)
        boxes[key] = (xs.min(), ys.min(), xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min())
    assert all(b[2:] == (32, 32) for b in boxes.values())
    assert boxes[(0, 0)][0] < boxes[(0, 1)][0] < boxes[(0, 2)][0]
    assert boxes[(4, 1)][1] > boxes[(2, 1)][1] > boxes[(1, 1)][1] > boxes[(0, 1)][1]
    assert (5, 2) not in boxes  # the last band is padded with a blank
    with pytest.raises(InputError, match="holds 4 samples"):
        render.render_columns(columns, rows=2, cols=2)
    many = render.render_columns(columns, rows=2, panel_size=32, colorbar=False)  # 3 per band
    assert many.canvas.get_width_height()[0] < render.render_columns(columns, panel_size=32, colorbar=False).canvas.get_width_height()[0]


def figure_image(figure, tmp_path) -> np.ndarray:
    return np.asarray(Image.open(render.save_figure(figure, tmp_path / "figure.png")).convert("RGB"))


def test_grid_of_clouds_and_images(tmp_path):
    points = sphere(500)
    photo = Image.new("RGB", (120, 80), (30, 90, 30))
    panels = [
        [render.ImagePanel(photo, BoxPair((20.0, 20.0, 60.0, 60.0), (5.0, 5.0, 110.0, 75.0)), title="photo"),
         render.CloudPanel(points, (points[:, 1] > 0).astype(float), title="GT")],
        [None, render.CloudPanel(points, np.zeros(500), view=(60, 30))],
    ]
    image = figure_image(render.render_grid(panels, panel_size=64), tmp_path)
    assert (image == np.array((255, 255, 0))).all(axis=2).any()  # the subject box
    reds = (image[:, :, 0] > 200) & (image[:, :, 1] < 80) & (image[:, :, 2] < 80)
    assert reds.sum() > 50  # the cloud's red half and the object box


def test_pdf_and_svg_are_written(tmp_path):
    figure = render.render_grid([[render.CloudPanel(sphere(300), np.linspace(0, 1, 300))]], panel_size=40)
    assert render.save_figure(figure, tmp_path / "a" / "figure.pdf").read_bytes().startswith(b"%PDF")
    assert b"<svg" in render.save_figure(figure, tmp_path / "figure.svg").read_bytes()[:2000]


def test_writes_are_atomic(tmp_path):
    target = tmp_path / "figure.png"
    target.write_bytes(b"previous")
    figure = render.render_grid([[solid((1, 2, 3))]], panel_size=32)

    def failing_savefig(path, **kwargs):
        Path(path).write_bytes(b"half a PNG")
        raise OSError(28, "No space left on device")

    figure.savefig = failing_savefig
    with pytest.raises(OutputError, match="figure.png"):
        render.save_figure(figure, target)
    assert target.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == ["figure.png"]  # no temporary file left


def test_grid_and_save_check_their_inputs(tmp_path):
    with pytest.raises(InputError, match="row 1 has 1 panels"):
        render.render_grid([[None, None], [None]])
    with pytest.raises(InputError, match="row_titles"):
        render.render_grid([[None]], row_titles=["a", "b"])
    with pytest.raises(InputError, match="column_titles"):
        render.render_grid([[None]], column_titles=["a", "b"])
    with pytest.raises(InputError, match=r"panels\[0\]\[0\]"):
        render.render_grid([["not a panel"]])
    figure = render.render_grid([[None]], panel_size=32)
    with pytest.raises(InputError, match="expected a .png"):
        render.save_figure(figure, tmp_path / "figure.jpg")
    (tmp_path / "folder.png").mkdir()
    with pytest.raises(OutputError, match="folder"):
        render.save_figure(figure, tmp_path / "folder.png")


# --------------------------------------------------------------------- iag-render


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    from iag.network.checkpoint import save_checkpoint
    from iag.network.model import IAG, IAGConfig

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "demo.pt"
    save_checkpoint(path, IAG(IAGConfig(image_backbone="mobilenet_v3_small", dim=64, point_width=0.125, group_scale=0.25)))
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """A tiny PIAD tree: SynthPIAD's when the generator is there, else the real samples."""
    root = tmp_path_factory.mktemp("piad") / "PIAD"
    try:
        from iag.synth import generate_dataset
    except ImportError:
        generate_dataset = None
    if generate_dataset is not None:
        generate_dataset(root, scale="tiny", progress=False)
        return root
    if not SAMPLES.is_dir():
        pytest.skip(f"no SynthPIAD generator and no PIAD samples at {SAMPLES}")
    (root / "Seen").mkdir(parents=True)
    for path in SAMPLES.iterdir():
        shutil.copy(path, root / "Seen" / path.name)
    return root


def run_cli(args, capsys) -> tuple[int, str, str]:
    from iag.cli.render import main

    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def written_size(out: str) -> tuple[int, int]:
    size = out.split("(")[1].split(" px")[0]
    width, height = size.split("x")
    return int(width), int(height)


def test_cli_pairs_end_to_end(dataset, checkpoint, tmp_path, capsys):
    out = tmp_path / "pairs.png"
    code, stdout, stderr = run_cli(
        ["pairs", "--data", dataset, "--setting", "Seen", "--checkpoint", checkpoint, "--count", "2",
         "--panel-size", "64", "--out", out], capsys)
    assert code == 0, stderr
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape[:2][::-1] == written_size(stdout)
    assert (image == np.array((255, 255, 0))).all(axis=2).any()  # subject boxes of the image row
    greyish = (np.abs(image.astype(int) - 170).max(axis=2) < 60) & (np.ptp(image.astype(int), axis=2) < 8)
    assert greyish.sum() > 200  # the ground-truth clouds' grey
    # Three rows (image, GT, prediction): taller than wide for two samples.
    width, height = written_size(stdout)
    assert height > width
    code, stdout, _ = run_cli(
        ["pairs", "--data", dataset, "--checkpoint", checkpoint, "--checkpoint", checkpoint, "--indices", "0",
         "--panel-size", "64", "--out", tmp_path / "two.pdf"], capsys)
    assert code == 0
    assert (tmp_path / "two.pdf").read_bytes().startswith(b"%PDF")
    assert written_size(stdout)[1] > height  # a fourth row for the second checkpoint
    code, _, stderr = run_cli(["pairs", "--data", dataset, "--checkpoint", checkpoint, "--indices", "0,999",
                               "--out", tmp_path / "f.png"], capsys)
    assert code == 2 and "999" in stderr and "out of range" in stderr
    # Images of a PIAD tree find their LabelMe boxes (beside them, or under Box/ for Img/).
    image = sorted(dataset.rglob("Img_Test_*.jpg"))[0]
    cloud = sorted(dataset.rglob("Point_Test_*.txt"))[0]
    code, _, stderr = run_cli(["cloud-images", "--checkpoint", checkpoint, "--cloud", cloud, "--images", image,
                               "--panel-size", "48", "--out", tmp_path / "tree.png"], capsys)
    assert code == 0, stderr


@needs_samples
def test_cli_image_clouds_and_cloud_images(checkpoint, tmp_path, capsys):
    bag, chair = SAMPLES / "Point_Test_Bag_1.txt", SAMPLES / "Point_Test_Chair_1.txt"
    code, stdout, stderr = run_cli(
        ["image-clouds", "--checkpoint", checkpoint, "--image", SAMPLES / "Img_Test_Bag_lift_1.jpg",
         "--clouds", bag, chair, "--panel-size", "64", "--view", "10,30", "--out", tmp_path / "ic.png"], capsys)
    assert code == 0, stderr
    assert (tmp_path / "ic.png").is_file() and "wrote" in stdout
    code, stdout, stderr = run_cli(
        ["cloud-images", "--checkpoint", checkpoint, "--cloud", chair,
         "--images", SAMPLES / "Img_Test_Chair_sit_1.jpg", SAMPLES / "Img_Test_Bag_lift_1.jpg",
         "--boxes", "20,300,380,560;10,10,390,600", SAMPLES / "Img_Test_Bag_lift_1.json",
         "--cmap", "viridis", "--panel-size", "64", "--cols", "1", "--out", tmp_path / "ci.png"], capsys)
    assert code == 0, stderr
    width, height = written_size(stdout)
    assert height > 2 * width  # one sample per band: two bands stacked


@needs_samples
@pytest.mark.parametrize(
    "args, words",
    [
        (["--out", "{tmp}/x.jpg"], "expected a .png"),
        (["--view", "up"], "ELEV,AZIM"),
        (["--cols", "0"], "--cols"),
        (["--clouds", "{tmp}/missing.txt"], "missing.txt"),
        (["--boxes", "1,2,3"], "box"),
        (["--affordance", "fly"], "--affordance"),
        (["--checkpoint", "{tmp}/none.pt"], "none.pt"),
        (["--device", "cuda:0"] if not torch.cuda.is_available() else ["--device", "tpu"], "device"),
    ],
)
def test_cli_bad_input_exits_2_without_traceback(checkpoint, tmp_path, capsys, args, words):
    base = {"--checkpoint": str(checkpoint), "--image": str(SAMPLES / "Img_Test_Bag_lift_1.jpg"),
            "--clouds": str(SAMPLES / "Point_Test_Bag_1.txt"), "--out": str(tmp_path / "f.png")}
    given = dict(zip(args[::2], [a.replace("{tmp}", str(tmp_path)) for a in args[1::2]]))
    merged = {**base, **given}
    argv = ["image-clouds"] + [x for kv in merged.items() for x in kv]
    code, _, stderr = run_cli(argv, capsys)
    assert code == 2
    assert stderr.startswith("error:") and words in stderr
    assert "Traceback" not in stderr
    assert not (tmp_path / "f.png").exists()


def test_cli_bad_dataset_and_box_count(checkpoint, tmp_path, capsys):
    code, _, stderr = run_cli(["pairs", "--data", tmp_path / "nowhere", "--checkpoint", checkpoint,
                               "--out", tmp_path / "f.png"], capsys)
    assert code == 2 and "nowhere" in stderr
    code, _, stderr = run_cli(["cloud-images", "--checkpoint", checkpoint, "--cloud", tmp_path / "c.npy",
                               "--images", tmp_path / "a.jpg", tmp_path / "b.jpg", "--boxes", "1,2,3,4",
                               "--out", tmp_path / "f.png"], capsys)
    assert code == 2 and "--boxes: 1 given for 2 images" in stderr
    assert not (tmp_path / "f.png").exists()


def test_cli_usage_errors_exit_2(capsys):
    from iag.cli.render import main

    with pytest.raises(SystemExit) as exit_info:
        main(["pairs", "--checkpoint", "x.pt", "--out", "f.png"])  # no --data
    assert exit_info.value.code == 2
    assert "--data" in capsys.readouterr().err


@pytest.mark.slow
def test_console_script_runs_in_a_subprocess(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "iag.cli.render", "image-clouds", "--checkpoint", str(tmp_path / "none.pt"),
         "--image", "x.jpg", "--clouds", "c.txt", "--out", str(tmp_path / "f.png")],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 2
    assert result.stderr.startswith("error:") and "Traceback" not in result.stderr
