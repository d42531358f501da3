"""Interactive pages (iag.render.share_page, iag-render page): the recording, the folder, bad outputs, the page in Chromium.

The recording is read back here with a decoder of viser's ``.viser`` format
written for the test (zstd, msgpack, aligned binary buffers), so the colours
of every step are checked against :func:`iag.render.colour_map` of the values
given. The browser tests serve a written folder with ``python -m http.server``
on loopback, block every request that leaves it, and look at the pixels.
Screenshots: /tmp/share_page_shots/.
"""

from __future__ import annotations

import io
import json
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zstandard
from PIL import Image

from iag.render import share_page
from iag.render.colours import COLOUR_BAR_MARGIN, colour_map
from iag.errors import InputError, OutputError
from iag.data.io import BoxPair
from iag.render.share_page import STEP_SECONDS, PageCamera, PageCloud, PageImage, SharePage

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "assets" / "synthpiad"
DEMO_MODEL = ROOT / "assets" / "demo_model.pt"
SHOTS = Path("/tmp/share_page_shots")
MB = 1_000_000


def sphere(n: int = 2048, seed: int = 0) -> np.ndarray:
    points = np.random.default_rng(seed).normal(size=(n, 3))
    return (points / np.linalg.norm(points, axis=1, keepdims=True)).astype(np.float32)


def quadrant_page(**kwargs) -> SharePage:
    """One sphere seen straight on: prediction 1 on the top half, ground truth 1 on the right half.

    So the error ``|pred - gt|`` is 1 on the top-left and bottom-right quarters.
    """
    points = sphere()
    prediction = (points[:, 1] > 0).astype(np.float32)
    truth = (points[:, 0] > 0).astype(np.float32)
    cloud = PageCloud(points, (0.0, 0.0, 0.0), prediction, truth, title="sphere", caption="top half",
                      name="quadrants on sphere", metrics={"AUC": 50.0, "aIOU": 0.0, "SIM": 0.5, "MAE": 0.5})
    camera = PageCamera((0.0, 0.0, 3.2), (0.0, 0.0, 0.0))
    return SharePage("quadrants", [cloud], camera=camera, point_size=0.05, **kwargs)


# --------------------------------------------------------------------- reading a recording back


def read_recording(data: bytes) -> tuple[float, list[tuple[float, dict]]]:
    """``(duration, [(time, message)])`` of a ``.viser`` file, binary placeholders replaced by numpy arrays."""
    inner_size = int.from_bytes(data[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=inner_size)
    assert len(inner) == inner_size
    header = int.from_bytes(inner[:8], "little")
    payload = msgspec.msgpack.decode(inner[8 : 8 + header])
    buffers, offset = [], 8 + header
    for length in payload["binaryBufferLengths"]:
        offset += (8 - offset % 8) % 8
        buffers.append(inner[offset : offset + length])
        offset += length

    def resolve(value):
        if isinstance(value, dict):
            if "__binary_index" in value:
                return np.frombuffer(buffers[value["__binary_index"]], dtype=value["dtype"])
            return {k: resolve(v) for k, v in value.items()}
        if isinstance(value, list):
            return [resolve(v) for v in value]
        return value

    return payload["durationSeconds"], [(t, resolve(m)) for t, m in payload["messages"]]


def colours_at(messages, name: str, when: float) -> np.ndarray | None:
    """The colours ``[N, 3]`` of node ``name`` after every message up to time ``when``."""
    colours = None
    for t, message in messages:
        if t > when or message.get("name") != name:
            continue
        if message["type"] == "PointCloudMessage":
            colours = message["props"]["colors"]
        elif message["type"] == "SceneNodeUpdateMessage" and "colors" in message["updates"]:
            colours = message["updates"]["colors"]
    return None if colours is None else np.asarray(colours).reshape(-1, 3)


def visible_at(messages, name: str, when: float) -> bool:
    shown = True
    for t, message in messages:
        if t <= when and message.get("name") == name and message["type"] == "SetSceneNodeVisibilityMessage":
            shown = message["visible"]
    return shown


def test_recording_steps_through_prediction_truth_and_error():
    page = quadrant_page()
    duration, messages = read_recording(share_page.record_scene(page))
    assert duration == pytest.approx(3 * STEP_SECONDS)
    cloud = page.clouds[0]
    expected = {
        "prediction": colour_map(cloud.prediction),
        "ground truth": colour_map(cloud.ground_truth),
        "error": colour_map(np.abs(cloud.prediction - cloud.ground_truth)),
    }
    for index, step in enumerate(share_page.STEPS):
        shown = colours_at(messages, "/clouds/cloud_00", share_page.step_time(index))
        np.testing.assert_array_equal(shown, expected[step], err_msg=step)
        labels = [m["props"]["text"] if m["type"] == "LabelMessage" else m["updates"]["text"]
                  for t, m in messages if m.get("name") == "/step" and t <= share_page.step_time(index)
                  and (m["type"] == "LabelMessage" or "text" in m.get("updates", {}))]
        assert step in labels[-1]
    # The points as given (float16 on the wire), and the camera as asked.
    [added] = [m for _, m in messages if m["type"] == "PointCloudMessage"]
    np.testing.assert_allclose(added["props"]["points"].reshape(-1, 3).astype(np.float32), cloud.points, atol=1e-3)
    [position] = [m["position"] for _, m in messages if m["type"] == "SetCameraPositionMessage"]
    assert position == pytest.approx([0.0, 0.0, 3.2])


def test_clouds_without_truth_hide_in_the_truth_steps_and_a_page_without_any_has_one_step():
    points = sphere(256)
    known = PageCloud(points, (0, 0, 0), np.zeros(256), np.ones(256))
    unknown = PageCloud(points, (3, 0, 0), np.full(256, 0.5))
    fixed = PageCloud(points, (6, 0, 0), np.ones(256), np.zeros(256), same_in_every_step=True)
    page = SharePage("three", [known, unknown, fixed])
    assert share_page.page_steps(page) == share_page.STEPS
    _, messages = read_recording(share_page.record_scene(page))
    truth_time = share_page.step_time(1)
    assert visible_at(messages, "/clouds/cloud_00", truth_time)
    assert not visible_at(messages, "/clouds/cloud_01", truth_time)
    assert visible_at(messages, "/clouds/cloud_01", share_page.step_time(0))
    np.testing.assert_array_equal(colours_at(messages, "/clouds/cloud_02", truth_time), colour_map(np.ones(256)))
    alone = SharePage("one", [unknown])
    assert share_page.page_steps(alone) == ("prediction",)
    duration, _ = read_recording(share_page.record_scene(alone))
    assert duration == 0.0  # a static scene: the player shows no timeline


def test_a_big_cloud_is_drawn_from_an_even_subset_of_its_points():
    count = share_page.MAX_PAGE_POINTS * 2 + 7
    points = sphere(count, seed=1)
    prediction = np.linspace(0.0, 1.0, count)
    page = SharePage("big", [PageCloud(points, (0, 0, 0), prediction, 1.0 - prediction)])
    _, messages = read_recording(share_page.record_scene(page))
    keep = share_page.drawn_points(count)
    assert keep.shape == (share_page.MAX_PAGE_POINTS,) and keep[0] == 0 and keep[-1] == count - 1
    assert np.all(np.diff(keep) >= 2)  # spread over the whole file, not its first points
    [added] = [m for _, m in messages if m["type"] == "PointCloudMessage"]
    np.testing.assert_allclose(added["props"]["points"].reshape(-1, 3).astype(np.float32), points[keep], atol=1e-3)
    np.testing.assert_array_equal(colours_at(messages, "/clouds/cloud_00", share_page.step_time(1)),
                                  colour_map(1.0 - prediction[keep]))
    np.testing.assert_array_equal(share_page.drawn_points(10), np.arange(10))


def test_page_inputs_are_checked():
    points = sphere(64)
    with pytest.raises(InputError, match=r"prediction expected \[64\]"):
        PageCloud(points, (0, 0, 0), np.zeros(63))
    with pytest.raises(InputError, match=r"points expected \[N, 3\]"):
        PageCloud(points[:, :2], (0, 0, 0), np.zeros(64))
    with pytest.raises(InputError, match="no cloud"):
        SharePage("empty", [])
    with pytest.raises(InputError, match="cmap"):
        SharePage("x", [PageCloud(points, (0, 0, 0), np.zeros(64))], cmap="jet")
    with pytest.raises(InputError, match="same point"):
        PageCamera((1.0, 1.0, 1.0), (1.0, 1.0, 1.0))


def test_grid_layout_matches_the_pairs_rule_and_keeps_cells_apart():
    assert share_page.grid_columns(24) == 6 and share_page.grid_columns(3) == 3
    layout = share_page.grid_layout(24)
    assert layout.columns == 6 and len(np.unique(layout.clouds[:, 1])) == 4  # 4 rows of 6
    gaps = np.linalg.norm(layout.clouds[:, None, :2] - layout.clouds[None, :, :2], axis=2) + np.eye(24) * 99
    assert gaps.min() > 2.2  # two unit-ball clouds never touch
    assert np.allclose(layout.clouds.mean(axis=0)[:2], [-share_page._THUMB_X / 2, 0.0])


# --------------------------------------------------------------------- the folder


def test_written_folder_has_every_file_and_opens_the_scene(tmp_path):
    image = Image.new("RGB", (120, 90), (30, 120, 200))
    page = SharePage(
        "a <pair> & its title", quadrant_page().clouds,
        [PageImage(image, BoxPair(object=(10, 10, 60, 60), subject=None), (-2.6, 0.0, 0.0), title="img")],
        subtitle="AUC 50.0",
    )
    out = tmp_path / "page"
    size = share_page.write_page(page, out)
    assert sorted(p.name for p in out.iterdir()) == sorted(share_page.PAGE_FILES)
    assert size == sum(p.stat().st_size for p in out.iterdir())
    index = (out / "index.html").read_text()
    assert "a &lt;pair&gt; &amp; its title" in index and "<pair>" not in index
    assert 'src="viewer.html?playbackPath=scene.viser&amp;initialCameraPosition=' in index
    assert (out / "viewer.html").read_bytes() == share_page.viser_client_path().read_bytes()
    record = json.loads((out / "page.json").read_text())
    assert [s["name"] for s in record["steps"]] == list(share_page.STEPS)
    assert record["clouds"][0]["metrics"]["SIM"] == 0.5
    bar = np.asarray(Image.open(out / "colorbar.png").convert("RGB"))
    ends = bar[12, COLOUR_BAR_MARGIN], bar[12, -1 - COLOUR_BAR_MARGIN]
    assert tuple(ends[0]) == (190, 190, 190) and tuple(ends[1]) == (255, 0, 0)  # grey at 0, red at 1
    # No file of the page points off the folder (the client, index.html): nothing to fetch at view time.
    for name in ("index.html", "page.json"):
        assert "http://" not in (out / name).read_text() and "https://" not in (out / name).read_text()


def test_zip_holds_the_same_folder():
    page = quadrant_page()
    archive = zipfile.ZipFile(io.BytesIO(share_page.page_zip(page, "iag_page_x")))
    assert sorted(archive.namelist()) == sorted(f"iag_page_x/{name}" for name in share_page.PAGE_FILES)
    assert archive.read("iag_page_x/viewer.html") == share_page.viser_client_path().read_bytes()
    with pytest.raises(InputError):
        share_page.page_zip(page, "../x")


def test_out_must_be_new_or_empty(tmp_path):
    page = quadrant_page()
    afile = tmp_path / "taken.html"
    afile.write_text("mine")
    with pytest.raises(OutputError, match="not a folder"):
        share_page.write_page(page, afile)
    assert afile.read_text() == "mine"
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("keep")
    with pytest.raises(OutputError, match="not empty"):
        share_page.write_page(page, full)
    assert [p.name for p in full.iterdir()] == ["keep.txt"]
    empty = tmp_path / "empty"
    empty.mkdir()
    share_page.write_page(page, empty)
    assert (empty / "index.html").is_file()


@pytest.mark.parametrize("existing", [False, True])
def test_a_failure_half_way_leaves_no_partial_folder(tmp_path, monkeypatch, existing):
    out = tmp_path / "page"
    if existing:
        out.mkdir()

    def failing_record(page):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(share_page, "record_scene", failing_record)
    with pytest.raises(OutputError, match="No space left"):
        share_page.write_page(quadrant_page(), out)
    assert [p.name for p in tmp_path.iterdir()] == (["page"] if existing else [])  # no .partial folder beside it
    if existing:
        assert list(out.iterdir()) == []


# --------------------------------------------------------------------- iag-render page


def run_cli(args, capsys) -> tuple[int, str, str]:
    from iag.cli.render import main

    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_cli_refuses_a_bad_out_before_any_work(tmp_path, monkeypatch, capsys):
    import iag

    def no_work(*args, **kwargs):
        raise AssertionError("a model was loaded before --out was checked")

    monkeypatch.setattr(iag, "load_model", no_work)
    afile = tmp_path / "page.html"
    afile.write_text("x")
    full = tmp_path / "full"
    full.mkdir()
    (full / "a.txt").write_text("a")
    for out, why in ((afile, "not a folder"), (full, "not empty")):
        # The data and the checkpoint do not exist either: --out is refused first.
        code, _, stderr = run_cli(["page", "--data", tmp_path / "nowhere", "--checkpoint", tmp_path / "none.pt",
                                   "--out", out], capsys)
        assert code == 2 and why in stderr and str(out) in stderr, stderr
    assert afile.read_text() == "x" and [p.name for p in full.iterdir()] == ["a.txt"]
    code, _, stderr = run_cli(["page", "--checkpoint", DEMO_MODEL, "--image", afile, "--out", tmp_path / "new"], capsys)
    assert code == 2 and "--points" in stderr
    assert not (tmp_path / "new").exists()


needs_assets = pytest.mark.skipif(not (ASSETS.is_dir() and DEMO_MODEL.is_file()), reason="the bundled assets are missing")


@pytest.mark.slow
@needs_assets
def test_cli_one_pair_and_a_4x6_grid_within_their_sizes(tmp_path, capsys):
    from iag.cli.inputs import spread_indices
    from iag.data.piad_dataset import PiadDataset

    one = tmp_path / "one"
    code, stdout, stderr = run_cli(["page", "--data", ASSETS, "--setting", "Seen", "--checkpoint", DEMO_MODEL,
                                    "--out", one], capsys)
    assert code == 0, stderr
    assert f"wrote {one}/" in stdout and "python -m http.server" in stdout
    one_size = sum(p.stat().st_size for p in one.iterdir())
    record = json.loads((one / "page.json").read_text())
    assert len(record["clouds"]) == 1 and record["source"]["test_indices"] == [0]
    assert record["source"]["setting"] == "Seen" and record["source"]["checkpoint"] == Path(DEMO_MODEL).name
    assert record["clouds"][0]["metrics"]["SIM"] > 0 and "Img_Test_" in record["title"] and "demo_model" in record["title"]
    grid = tmp_path / "grid"
    code, _, stderr = run_cli(["page", "--data", ASSETS, "--setting", "Seen", "--checkpoint", DEMO_MODEL,
                               "--pairs", "24", "--out", grid], capsys)
    assert code == 0, stderr
    grid_size = sum(p.stat().st_size for p in grid.iterdir())
    record = json.loads((grid / "page.json").read_text())
    total = len(PiadDataset(ASSETS, "Seen", "test"))
    assert record["source"]["test_indices"] == spread_indices(24, total)  # as iag-render pairs --count 24 chooses them
    assert len(record["clouds"]) == 24 and len(record["images"]) == 24
    assert len({c["centre"][1] for c in record["clouds"]}) == 4  # a 4x6 grid
    print(f"page sizes: one pair {one_size / MB:.2f} MB, 24 pairs {grid_size / MB:.2f} MB")
    assert one_size <= 5 * MB and grid_size <= 25 * MB


@needs_assets
def test_cli_a_pair_of_your_own_with_and_without_ground_truth(tmp_path, capsys):
    image = ASSETS / "Seen" / "Img" / "Test" / "Bag" / "grasp" / "Img_Test_Bag_grasp_141.jpg"
    boxes = ASSETS / "Seen" / "Box" / "Test" / "Bag" / "grasp" / "Img_Test_Bag_grasp_141.json"
    cloud = ASSETS / "Seen" / "Point" / "Test" / "Bag" / "Point_Test_Bag_57.txt"
    code, _, stderr = run_cli(["page", "--checkpoint", DEMO_MODEL, "--image", image, "--boxes", boxes,
                               "--points", cloud, "--out", tmp_path / "labelled"], capsys)
    assert code == 0, stderr
    record = json.loads((tmp_path / "labelled" / "page.json").read_text())
    assert [s["name"] for s in record["steps"]] == list(share_page.STEPS)
    assert record["title"] == "Img_Test_Bag_grasp_141 on Point_Test_Bag_57 · model demo_model"
    # The same points without labels (.npy): no truth, so the prediction alone.
    from iag.data.io import read_piad_points

    np.save(tmp_path / "bag.npy", read_piad_points(cloud).points)
    code, _, stderr = run_cli(["page", "--checkpoint", DEMO_MODEL, "--image", image, "--boxes", boxes,
                               "--points", tmp_path / "bag.npy", "--out", tmp_path / "plain"], capsys)
    assert code == 0, stderr
    record = json.loads((tmp_path / "plain" / "page.json").read_text())
    assert [s["name"] for s in record["steps"]] == ["prediction"] and record["clouds"][0]["metrics"] is None
    assert record["subtitle"] == "no ground truth for this cloud"


# --------------------------------------------------------------------- in the browser


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class StaticServer:
    """``python -m http.server`` on a free loopback port, serving ``folder``."""

    def __init__(self, folder: Path):
        self.port = free_port()
        self.process = subprocess.Popen(
            [sys.executable, "-m", "http.server", str(self.port), "--bind", "127.0.0.1", "--directory", str(folder)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return
            except OSError:
                time.sleep(0.1)
        self.stop()
        raise AssertionError("python -m http.server did not start")

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def stop(self) -> None:
        self.process.terminate()
        self.process.wait(timeout=10)


def open_page(page, server: StaticServer) -> list[str]:
    """Open the page with every request off the loopback server refused; the list of refused URLs."""
    refused: list[str] = []

    def route(request_route):
        url = request_route.request.url
        if url.startswith((server.url, "data:", "blob:")):
            request_route.continue_()
        else:
            refused.append(url)
            request_route.abort()

    page.route("**/*", route)
    page.goto(server.url)
    # The step buttons follow the player's time field once the recording has loaded.
    page.wait_for_function("document.querySelector('#view').contentDocument?.querySelector('canvas') !== null",
                           timeout=30000)
    return refused


def view_pixels(page, name: str) -> np.ndarray:
    """The 3D view's canvas (the player's bar under it left out), as RGB ``[H, W, 3]`` int."""
    SHOTS.mkdir(parents=True, exist_ok=True)
    canvases = page.frame_locator("#view").locator("canvas")
    sizes = [(c.bounding_box() or {"width": 0, "height": 0}) for c in canvases.all()]
    largest = max(range(len(sizes)), key=lambda i: sizes[i]["width"] * sizes[i]["height"])
    png = canvases.nth(largest).screenshot(path=str(SHOTS / f"{name}.png"))
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def red_and_grey(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the paper map's red end (shaded as the client shades points) and of its grey start."""
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    red = (r > 150) & (g < 90) & (b < 90)
    grey = (np.abs(r - g) < 10) & (np.abs(g - b) < 10) & (r > 110) & (r < 215)
    return red, grey


def on_paper_map(pixels: np.ndarray) -> np.ndarray:
    """Pixels on the grey-to-red line of the paper map, shaded or not: green equals blue, red at least that."""
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    return (np.abs(g - b) < 14) & (r >= g - 6) & (r > 90) & ~((r > 245) & (g > 245))


def changed_between(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Pixels that differ between two screenshots of the view and are neither background (white) nor
    text (dark) in either: the clouds' (the images stay; the step label's text is left out)."""
    inked = [(shot.max(axis=2) >= 90) & (shot.min(axis=2) <= 240) for shot in (first, second)]
    return (np.abs(first - second).max(axis=2) > 40) & inked[0] & inked[1]


def choose_step(page, step: str) -> None:
    page.get_by_role("button", name=step, exact=True).click()
    page.wait_for_function(f"document.body.dataset.step === '{list(share_page.STEPS).index(step)}'", timeout=10000)
    time.sleep(1.0)  # a few frames of the software renderer


def wait_for_colours(page, name: str, condition, timeout: float = 30.0) -> np.ndarray:
    deadline = time.monotonic() + timeout
    while True:
        pixels = view_pixels(page, name)
        if condition(pixels) or time.monotonic() > deadline:
            return pixels
        time.sleep(0.5)


@pytest.mark.slow
@pytest.mark.browser
@pytest.mark.timeout(180)
def test_page_in_chromium_shows_each_step_where_the_values_say(page, tmp_path):
    folder = tmp_path / "quadrants"
    share_page.write_page(quadrant_page(), folder)
    server = StaticServer(folder)
    try:
        refused = open_page(page, server)
        choose_step(page, "prediction")
        pixels = wait_for_colours(page, "prediction", lambda p: red_and_grey(p)[0].sum() > 2000)
        red, grey = red_and_grey(pixels)
        cloud = red | grey
        assert red.sum() > 2000 and grey.sum() > 2000, (red.sum(), grey.sum())
        centre_y, centre_x = np.argwhere(cloud).mean(axis=0)
        red_y, red_x = np.argwhere(red).mean(axis=0)
        assert red_y < centre_y - 20 and abs(red_x - centre_x) < 20  # the prediction lights the top half

        choose_step(page, "ground truth")
        red, grey = red_and_grey(view_pixels(page, "ground_truth"))
        red_y, red_x = np.argwhere(red).mean(axis=0)
        assert red.sum() > 2000 and red_x > centre_x + 20 and abs(red_y - centre_y) < 20  # the truth: the right half

        choose_step(page, "error")
        red, grey = red_and_grey(view_pixels(page, "error"))
        ys, xs = np.argwhere(red).T
        top_left = ((ys < centre_y) & (xs < centre_x)).sum()
        bottom_right = ((ys > centre_y) & (xs > centre_x)).sum()
        others = red.sum() - top_left - bottom_right
        assert min(top_left, bottom_right) > 4 * others  # |pred - gt| = 1 on the two diagonal quarters
        assert refused == []  # nothing but the folder itself was asked for
    finally:
        server.stop()


@pytest.mark.slow
@needs_assets
@pytest.mark.browser
@pytest.mark.timeout(240)
def test_cli_page_in_chromium_has_heatmap_colours_and_a_truth_step(page, tmp_path, capsys):
    folder = tmp_path / "one"
    code, _, stderr = run_cli(["page", "--data", ASSETS, "--checkpoint", DEMO_MODEL, "--indices", "0", "--out", folder],
                              capsys)
    assert code == 0, stderr
    record = json.loads((folder / "page.json").read_text())
    server = StaticServer(folder)
    try:
        refused = open_page(page, server)
        assert page.locator("h1").inner_text() == record["title"]
        choose_step(page, "prediction")
        prediction = wait_for_colours(page, "cli_prediction", lambda p: red_and_grey(p)[0].sum() > 300)
        red, grey = red_and_grey(prediction)
        assert red.sum() > 300 and grey.sum() > 300  # the cloud, in the paper's grey to red
        choose_step(page, "ground truth")
        truth = view_pixels(page, "cli_ground_truth")
        changed = changed_between(prediction, truth)
        assert changed.sum() > 200  # the cloud's colours changed to the truth's
        # What changed is the cloud, drawn in the paper's map in both steps.
        assert on_paper_map(prediction)[changed].mean() > 0.9 and on_paper_map(truth)[changed].mean() > 0.9
        assert refused == []
    finally:
        server.stop()
