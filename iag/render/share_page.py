"""Interactive 3D pages of results: static files that open in any browser, with no Python.

A page is a folder that any static file server (``python -m http.server``,
GitHub Pages, a lab web server) can serve as it is::

    index.html     the page: its title (image, cloud, model, metrics), the colour
                   bar, a button per step, the 3D view (viewer.html in a frame)
                   and a table of every pair's metrics
    viewer.html    viser's own web client, the build shipped inside the installed
                   viser package, copied unchanged (one self-contained file)
    scene.viser    the recorded scene, which the client plays back
                   (``viewer.html?playbackPath=scene.viser``)
    colorbar.png   the colour map from heatmap 0 to 1
    page.json      what the page shows, for programs: steps and their times,
                   each cloud's name and metrics, the camera, viser's version

Nothing is fetched from elsewhere when the page is viewed. The scene is
recorded with viser's scene serializer from a private, short-lived viser
server on the loopback interface (nothing connects to it).

**Steps.** The page's timeline steps through ``prediction``, ``ground
truth`` and the absolute ``error`` ``|prediction - ground truth|``, each for
:data:`STEP_SECONDS`, and loops; the step buttons above the view (or the
player's bar under it) hold one step. Clouds without a ground truth are
hidden in the last two steps; without any ground truth the page has the
prediction only. The camera starts where :class:`PageCamera` says (the
browser's camera when the explorer exports), and the reader orbits freely.

- :class:`PageCloud`, :class:`PageImage`, :class:`PageCamera`,
  :class:`SharePage`: what a page shows.
- :func:`pair_layout`, :func:`grid_layout`: where one pair, or a grid of
  pairs, goes in the scene.
- :func:`write_page`: the folder, written atomically; :func:`page_zip`: the
  same folder as a zip archive (the explorer's download).
- :func:`check_page_folder`: refuse an output before any work.
"""

from __future__ import annotations

import contextlib
import html
import io
import json
import logging
import math
import shutil
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from iag.atomic import atomic_directory
from iag.render.colours import CMAPS, colour_bar_image, colour_map
from iag.errors import FileFormatError, InputError, OutputError
from iag.data.io import BoxPair
from iag.render.images import image_with_boxes

__all__ = [
    "GRID_VIEW",
    "MAX_PAGE_POINTS",
    "METRICS",
    "PAGE_FILES",
    "PAIR_VIEW",
    "STEPS",
    "STEP_SECONDS",
    "PageCamera",
    "PageCloud",
    "PageImage",
    "PageLayout",
    "SharePage",
    "camera_from_view",
    "check_page_folder",
    "drawn_points",
    "fit_camera",
    "format_metric",
    "grid_columns",
    "grid_layout",
    "metrics_line",
    "page_steps",
    "page_zip",
    "pair_layout",
    "record_scene",
    "step_time",
    "thumbnail",
    "viser_client_path",
    "write_page",
]

log = logging.getLogger(__name__)

STEPS: tuple[str, ...] = ("prediction", "ground truth", "error")
STEP_SECONDS = 3.0  # how long the looping timeline holds each step
PAGE_FILES: tuple[str, ...] = ("index.html", "viewer.html", "scene.viser", "colorbar.png", "page.json")

_PLANE_WXYZ = (0.0, 1.0, 0.0, 0.0)  # pi about x: an image plane upright, facing a camera on +z (as the explorer's)
_MAIN_IMAGE_HEIGHT = 2.0
_MAIN_IMAGE_MAX_WIDTH = 2.4
_MAIN_IMAGE_X = -2.6  # the explorer's main view: image left of the cloud
_CELL_WIDTH = 4.3  # a grid cell: thumbnail (left) and cloud (right)
_CELL_HEIGHT = 3.0
_THUMB_HEIGHT = 1.7
_THUMB_MAX_WIDTH = 1.6
_THUMB_X = -1.95  # thumbnail centre relative to its cloud
_MAIN_TEXTURE_PX = 768  # longest side of an image texture sent to the page
_THUMB_TEXTURE_PX = 256
_JPEG_QUALITY = 85
_DEFAULT_FOV = math.radians(50.0)
_DEFAULT_ASPECT = 1.7  # the page's 3D view is wider than tall
_NO_TRUTH = "no ground truth"
MAX_PAGE_POINTS = 40_000  # a bigger cloud (an upload) is drawn from this many of its points, evenly spread
_STEP_LABEL_LIFT = 0.35  # the step label's height above the scene
PAIR_VIEW = (8.0, -15.0)  # one pair: a little from above and the left, the image still square on
GRID_VIEW = (0.0, 0.0)  # a grid: straight on, so rows and columns stay lined up


# --------------------------------------------------------------------- what a page shows


@dataclass(frozen=True)
class PageCloud:
    """One cloud of a page, coloured by the step on show.

    ``points [N, 3]`` are drawn about ``centre`` (PIAD-normalised clouds fit
    a unit ball); ``prediction [N]`` and ``ground_truth [N]`` (None when
    unknown) are in [0, 1]. ``same_in_every_step``: a copy that shows fixed
    values (e.g. a ground-truth copy of a study) keeps ``prediction`` in every step.
    """

    points: np.ndarray
    centre: tuple[float, float, float]
    prediction: np.ndarray
    ground_truth: np.ndarray | None = None
    title: str = ""  # the label above the cloud
    caption: str = ""  # the label below (predicted top-1, SIM)
    name: str = ""  # the pair it shows, for the metrics table ("image on cloud")
    metrics: Mapping[str, float] | None = None  # AUC, aIOU, SIM, MAE of the pair
    same_in_every_step: bool = False

    def __post_init__(self):
        points = np.asarray(self.points, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 1:
            raise InputError(f"cloud {self.name or self.title!r}: points expected [N, 3], got {list(points.shape)}")
        if not np.isfinite(points).all():
            raise InputError(f"cloud {self.name or self.title!r}: points are not all finite")
        object.__setattr__(self, "points", points)
        for attribute in ("prediction", "ground_truth"):
            values = getattr(self, attribute)
            if values is None:
                continue
            values = np.asarray(values, dtype=np.float32)
            if values.shape != (points.shape[0],):
                raise InputError(
                    f"cloud {self.name or self.title!r}: {attribute} expected [{points.shape[0]}], got {list(values.shape)}"
                )
            object.__setattr__(self, attribute, values)
        object.__setattr__(self, "centre", tuple(float(c) for c in self.centre))

    def values(self, step: str) -> np.ndarray | None:
        """``[N]`` what the cloud shows in ``step`` (one of :data:`STEPS`); None: hidden in that step."""
        if step == "prediction" or self.same_in_every_step:
            return self.prediction
        if self.ground_truth is None:
            return None
        if step == "ground truth":
            return self.ground_truth
        if step == "error":
            return np.abs(self.prediction - self.ground_truth)
        raise InputError(f"step: {step!r}, expected one of {', '.join(STEPS)}")


@dataclass(frozen=True)
class PageImage:
    """An interaction image (its boxes drawn on it) as an upright plane ``height`` high at ``centre``."""

    image: Image.Image
    boxes: BoxPair | None
    centre: tuple[float, float, float]
    height: float = _MAIN_IMAGE_HEIGHT
    max_width: float = _MAIN_IMAGE_MAX_WIDTH
    title: str = ""  # the label above the plane
    texture_px: int = _MAIN_TEXTURE_PX

    def plane_size(self) -> tuple[float, float]:
        """``(width, height)`` in world units: ``height`` high, or ``max_width`` wide for a wide image."""
        width, height = self.image.size
        render_w = self.height * width / height
        if render_w > self.max_width:
            return self.max_width, self.max_width * height / width
        return render_w, self.height


@dataclass(frozen=True)
class PageCamera:
    """Where the page's camera starts (viser world coordinates, +y up); ``fov`` vertical, in radians."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = _DEFAULT_FOV

    def __post_init__(self):
        for name in ("position", "look_at", "up"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.shape != (3,) or not np.isfinite(value).all():
                raise InputError(f"camera {name}: expected 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        if np.allclose(self.position, self.look_at):
            raise InputError("camera: position and look_at are the same point")
        if not 0.05 < float(self.fov) < 3.0:
            raise InputError(f"camera fov: expected 0.05..3 radians, got {self.fov}")
        object.__setattr__(self, "fov", float(self.fov))


@dataclass(frozen=True)
class SharePage:
    """Everything a page shows. ``camera`` None: :func:`fit_camera` from the three-quarter ``view``."""

    title: str
    clouds: Sequence[PageCloud]
    images: Sequence[PageImage] = ()
    subtitle: str = ""  # a line under the title (the model, the data)
    cmap: str = "paper"  # "paper" (grey to red) or "viridis"
    camera: PageCamera | None = None
    view: tuple[float, float] = PAIR_VIEW  # (elevation, azimuth) in degrees, iag.render's convention
    point_size: float = 0.03
    metadata: Mapping[str, object] = field(default_factory=dict)  # page.json's "source": what made the page

    def __post_init__(self):
        if not self.clouds:
            raise InputError("page: no cloud to show")
        if self.cmap not in CMAPS:
            raise InputError(f"page cmap: {self.cmap!r}, expected one of {', '.join(CMAPS)}")
        if not 0.0 < self.point_size <= 1.0:
            raise InputError(f"page point size: expected 0 < size <= 1, got {self.point_size}")


def page_steps(page: SharePage) -> tuple[str, ...]:
    """The steps of ``page``'s timeline: all of :data:`STEPS` when a cloud has a ground truth, else the prediction."""
    if any(c.ground_truth is not None and not c.same_in_every_step for c in page.clouds):
        return STEPS
    return STEPS[:1]


def step_time(index: int) -> float:
    """A time (seconds) on the timeline inside step ``index``: its middle."""
    return (index + 0.5) * STEP_SECONDS


# --------------------------------------------------------------------- layouts


@dataclass(frozen=True)
class PageLayout:
    """Centres ``[C, 3]`` of the clouds, and of each one's image (None: no image of its own)."""

    clouds: np.ndarray
    images: np.ndarray | None
    columns: int


def pair_layout() -> PageLayout:
    """One pair as the explorer's main view shows it: the image at x = -2.6, the cloud at the origin."""
    return PageLayout(np.zeros((1, 3)), np.array([[_MAIN_IMAGE_X, 0.0, 0.0]]), 1)


def grid_columns(count: int) -> int:
    """Columns of a grid of ``count`` pairs: one row up to 4, else about 4:3 (24 pairs: 6 columns, 4 rows)."""
    if count < 1:
        raise InputError(f"grid: {count} pairs, expected at least 1")
    return count if count <= 4 else math.ceil(math.sqrt(count * 4.0 / 3.0))


def grid_layout(count: int, columns: int | None = None) -> PageLayout:
    """``count`` pairs row by row from the top left, each its image left of its cloud, centred on the origin."""
    columns = grid_columns(count) if columns is None else int(columns)
    if columns < 1:
        raise InputError(f"columns: expected a positive number, got {columns}")
    columns = min(columns, count)
    rows = math.ceil(count / columns)
    index = np.arange(count)
    x = (index % columns - (columns - 1) / 2.0) * _CELL_WIDTH + (-_THUMB_X) / 2.0
    y = ((rows - 1) / 2.0 - index // columns) * _CELL_HEIGHT
    clouds = np.stack([x, y, np.zeros(count)], axis=1)
    return PageLayout(clouds, clouds + np.array([_THUMB_X, 0.0, 0.0]), columns)


def thumbnail(image: Image.Image, boxes: BoxPair | None, centre: Sequence[float], title: str = "") -> PageImage:
    """A grid cell's image: smaller than the main view's, with a smaller texture."""
    return PageImage(image, boxes, tuple(float(c) for c in centre), _THUMB_HEIGHT, _THUMB_MAX_WIDTH, title,
                     _THUMB_TEXTURE_PX)


# --------------------------------------------------------------------- camera


def camera_from_view(view: Sequence[float], look_at: Sequence[float], distance: float, fov: float = _DEFAULT_FOV) -> PageCamera:
    """A camera ``distance`` from ``look_at`` seen from ``view = (elevation, azimuth)`` degrees (y up;
    azimuth 0: the camera on +z, as :mod:`iag.render`)."""
    elevation, azimuth = (math.radians(float(v)) for v in view)
    toward = np.array([math.sin(azimuth) * math.cos(elevation), math.sin(elevation), math.cos(azimuth) * math.cos(elevation)])
    centre = np.asarray(look_at, dtype=np.float64)
    return PageCamera(tuple(centre + distance * toward), tuple(centre), (0.0, 1.0, 0.0), fov)


def _bounds(page: SharePage) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners ``[3]`` of everything in the scene, labels' room included."""
    lows, highs = [], []
    for cloud in page.clouds:
        centre = np.asarray(cloud.centre)
        lows.append(centre + cloud.points.min(axis=0) - (0.0, 0.35, 0.0))
        highs.append(centre + cloud.points.max(axis=0) + (0.0, 0.35, 0.0))
    for image in page.images:
        width, height = image.plane_size()
        centre = np.asarray(image.centre)
        lows.append(centre - (width / 2, height / 2, 0.0))
        highs.append(centre + (width / 2, height / 2 + 0.3, 0.0))
    return np.min(lows, axis=0), np.max(highs, axis=0)


def fit_camera(page: SharePage, aspect: float = _DEFAULT_ASPECT) -> PageCamera:
    """A camera from ``page.view`` that sees the whole scene in a view ``aspect`` times wider than tall."""
    low, high = _bounds(page)
    high = high + (0.0, _STEP_LABEL_LIFT, 0.0)  # room for the step label above everything
    centre = (low + high) / 2.0
    half = math.tan(_DEFAULT_FOV / 2.0)
    width, height, depth = high - low
    distance = max(height / 2.0 / half, width / 2.0 / (half * aspect)) * 1.08 + depth / 2.0
    return camera_from_view(page.view, centre, max(distance, 1.5))


# --------------------------------------------------------------------- pictures


def _png(pixels: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG", optimize=True)
    return buffer.getvalue()


# --------------------------------------------------------------------- the recorded scene


@contextlib.contextmanager
def _quiet_stdout():
    # viser prints a banner when a server starts and a line when it stops; a library must not print.
    with contextlib.redirect_stdout(io.StringIO()):
        yield


def _step_label(steps: Sequence[str], index: int) -> str:
    if len(steps) == 1:
        return "prediction"
    name = {"error": "error |prediction - ground truth|"}.get(steps[index], steps[index])
    return f"step {index + 1}/{len(steps)}: {name}"


def drawn_points(count: int) -> np.ndarray:
    """Indices of the points a page draws of a cloud of ``count``: all, or :data:`MAX_PAGE_POINTS` evenly
    spread over the file's order (so one upload cannot make a page of hundreds of megabytes)."""
    if count <= MAX_PAGE_POINTS:
        return np.arange(count)
    return np.unique(np.linspace(0, count - 1, MAX_PAGE_POINTS).round().astype(np.int64))


def record_scene(page: SharePage) -> bytes:
    """The page's scene as a ``.viser`` recording (viser's scene serializer): images, clouds, labels, camera;
    one step of :func:`page_steps` every :data:`STEP_SECONDS` (a static scene for one step)."""
    import viser

    steps = page_steps(page)
    camera = page.camera or fit_camera(page)
    low, high = _bounds(page)
    with _quiet_stdout():
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        # Before anything is added, so the recording holds every message of the scene.
        serializer = server.get_scene_serializer()
        scene = server.scene
        scene.set_up_direction("+y")
        server.initial_camera.up = camera.up
        server.initial_camera.position = camera.position
        server.initial_camera.look_at = camera.look_at
        server.initial_camera.fov = camera.fov
        for i, picture in enumerate(page.images):
            width, height = picture.plane_size()
            texture = image_with_boxes(picture.image, picture.boxes, size=picture.texture_px)
            scene.add_image(f"/images/image_{i:02d}", texture, width, height, format="jpeg", jpeg_quality=_JPEG_QUALITY,
                            wxyz=_PLANE_WXYZ, position=picture.centre, cast_shadow=False, receive_shadow=False)
            if picture.title:
                at = np.asarray(picture.centre) + (0.0, height / 2.0 + 0.1, 0.0)
                scene.add_label(f"/images/title_{i:02d}", picture.title, position=tuple(at), anchor="bottom-center")
        nodes = []
        for i, cloud in enumerate(page.clouds):
            keep = drawn_points(cloud.points.shape[0])
            values = cloud.values(steps[0])
            centre = np.asarray(cloud.centre)
            node = scene.add_point_cloud(
                f"/clouds/cloud_{i:02d}", cloud.points[keep], colour_map(values[keep], page.cmap),
                point_size=page.point_size, point_shape="circle", position=cloud.centre,
            )
            top = centre + (0.0, float(cloud.points[:, 1].max()) + 0.12, 0.0)
            bottom = centre + (0.0, float(cloud.points[:, 1].min()) - 0.1, 0.0)
            if cloud.title:
                scene.add_label(f"/clouds/title_{i:02d}", cloud.title, position=tuple(top), anchor="bottom-center")
            caption = scene.add_label(f"/clouds/caption_{i:02d}", cloud.caption or " ", position=tuple(bottom),
                                      anchor="top-center")
            nodes.append((node, caption, keep))
        step = scene.add_label("/step", _step_label(steps, 0), position=((low[0] + high[0]) / 2, high[1] + _STEP_LABEL_LIFT, 0.0),
                               anchor="bottom-center", font_screen_scale=1.3)
        for index in range(1, len(steps)):
            serializer.insert_sleep(STEP_SECONDS)
            for cloud, (node, caption, keep) in zip(page.clouds, nodes):
                values = cloud.values(steps[index])
                if values is None:
                    node.visible = False
                    caption.text = _NO_TRUTH
                else:
                    node.colors = colour_map(values[keep], page.cmap)
                    node.visible = True
                    caption.text = cloud.caption or " "
            step.text = _step_label(steps, index)
        if len(steps) > 1:
            serializer.insert_sleep(STEP_SECONDS)  # the last step lasts as long as the others
        return serializer.serialize()
    finally:
        with _quiet_stdout():
            server.stop()


# --------------------------------------------------------------------- the folder


def viser_client_path() -> Path:
    """The built web client inside the installed viser package (one self-contained ``index.html``)."""
    import viser

    path = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
    if not path.is_file():
        raise FileFormatError(path, "viser's built web client is missing; reinstall viser (pip install viser==1.1.1)")
    return path


def check_page_folder(path: str | Path) -> Path:
    """``path`` if a page may be written there (absent, or an empty folder); else :class:`OutputError`."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise OutputError(f"{path}: exists and is not a folder (expected a new or empty folder for the page)")
        if any(path.iterdir()):
            raise OutputError(f"{path}: folder is not empty (expected a new or empty folder for the page)")
    return path


def _viewer_query(camera: PageCamera) -> str:
    def vector(values):
        return ",".join(f"{v:.4f}" for v in values)

    # The camera in the URL too: URL parameters outrank the recording's initial camera in the client, so
    # the looping timeline never moves the reader's camera back.
    return (
        f"playbackPath=scene.viser&initialCameraPosition={vector(camera.position)}"
        f"&initialCameraLookAt={vector(camera.look_at)}&initialCameraUp={vector(camera.up)}"
        f"&initialCameraFov={camera.fov:.4f}"
    )


def format_metric(name: str, value: float | None) -> str:
    """A metric as pages show it: AUC and aIOU (percent) to 0.1, SIM and MAE to 0.001, ``n/a`` when undefined."""
    if value is None or not math.isfinite(float(value)):
        return "n/a"
    return f"{value:.1f}" if name in ("AUC", "aIOU") else f"{value:.3f}"


METRICS: tuple[str, ...] = ("AUC", "aIOU", "SIM", "MAE")


def metrics_line(metrics: Mapping[str, float]) -> str:
    """``AUC 86.3 · aIOU 36.4 · SIM 0.614 · MAE 0.286``."""
    return " · ".join(f"{name} {format_metric(name, metrics.get(name))}" for name in METRICS)


def _metrics_table(page: SharePage) -> str:
    rows = [c for c in page.clouds if c.metrics is not None]
    if not rows:
        return ""
    head = "".join(f"<th>{m}</th>" for m in METRICS)
    body = []
    for cloud in rows:
        cells = "".join(f"<td>{format_metric(m, cloud.metrics.get(m))}</td>" for m in METRICS)
        body.append(f"<tr><th scope=row>{html.escape(cloud.name or cloud.title)}</th><td>{html.escape(cloud.caption)}</td>{cells}</tr>")
    return (
        f"<details{' open' if len(rows) <= 6 else ''}><summary>Metrics of {'this pair' if len(rows) == 1 else f'the {len(rows)} pairs'}"
        " (AUC and aIOU in percent)</summary><table><thead><tr><th>pair</th><th>prediction</th>"
        f"{head}</tr></thead><tbody>{''.join(body)}</tbody></table></details>"
    )


_STYLE = """
html, body { margin: 0; height: 100%; font-family: system-ui, sans-serif; color: #222; background: #fff; }
body { display: flex; flex-direction: column; }
header { padding: 10px 16px 6px; border-bottom: 1px solid #e4e4e4; }
h1 { font-size: 1.15em; margin: 0 0 2px; }
.subtitle { margin: 0 0 6px; color: #555; font-size: 0.92em; }
.bar { display: flex; flex-wrap: wrap; align-items: center; gap: 10px 18px; font-size: 0.9em; }
.steps button { font: inherit; padding: 3px 10px; margin-right: 4px; border: 1px solid #bbb; border-radius: 4px;
  background: #f6f6f6; cursor: pointer; }
.steps button[aria-pressed="true"] { background: #222; color: #fff; border-color: #222; }
.help { color: #666; }
details { font-size: 0.85em; margin-top: 4px; }
table { border-collapse: collapse; margin: 4px 0; }
th, td { padding: 1px 8px; text-align: right; border-bottom: 1px solid #eee; }
th[scope=row], td:nth-child(2) { text-align: left; }
iframe { flex: 1; width: 100%; border: 0; min-height: 300px; }
"""

_SCRIPT = """
const STEP_SECONDS = %(seconds)s;
const STEP_TIMES = %(times)s;
const frame = document.getElementById("view");
const buttons = Array.from(document.querySelectorAll(".steps button"));
// The player's time field under the 3D view (the frame is served from the same folder, so it is ours to read).
function timeField() {
  const doc = frame.contentDocument;
  if (!doc) return null;
  for (const input of doc.querySelectorAll("input")) {
    if (!input.readOnly && /^-?[0-9]+([.][0-9]+)?$/.test(input.value)) return input;
  }
  return null;
}
function showStep(index) {
  const input = timeField();
  if (!input) return false;
  const setValue = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  setValue.call(input, STEP_TIMES[index].toFixed(2));
  input.dispatchEvent(new Event("input", { bubbles: true }));  // the player holds (pauses at) this time
  return true;
}
buttons.forEach((button, index) => button.addEventListener("click", () => showStep(index)));
setInterval(() => {
  const input = timeField();
  if (!input) return;
  const step = Math.min(STEP_TIMES.length - 1, Math.floor(parseFloat(input.value) / STEP_SECONDS));
  buttons.forEach((button, index) => button.setAttribute("aria-pressed", String(index === step)));
  document.body.dataset.step = String(step);
}, 200);
"""


def _index_html(page: SharePage, steps: Sequence[str], camera: PageCamera) -> str:
    title = html.escape(page.title)
    subtitle = f'<p class="subtitle">{html.escape(page.subtitle)}</p>' if page.subtitle else ""
    if len(steps) > 1:
        buttons = "".join(f'<button type="button" aria-pressed="false">{html.escape(s)}</button>' for s in steps)
        steps_html = f'<span class="steps" role="group" aria-label="step">{buttons}</span>'
        help_text = (f"The view steps through {', '.join(steps)} every {STEP_SECONDS:g} s; a button holds one step, "
                     "the bar under the view plays or scrubs. Drag to orbit, scroll to zoom.")
    else:
        steps_html = ""
        help_text = "Drag to orbit, scroll to zoom, right-drag to pan."
    times = json.dumps([step_time(i) for i in range(len(steps))])
    script = _SCRIPT % {"seconds": json.dumps(STEP_SECONDS), "times": times} if len(steps) > 1 else ""
    return f"""<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>{_STYLE}</style>
</head>
<body data-step="0">
<header>
<h1>{title}</h1>
{subtitle}
<div class="bar">
{steps_html}
<img src="colorbar.png" alt="colour bar: heatmap from 0 (left) to 1 (right)" width="320" height="44">
<span class="help">{html.escape(help_text)}</span>
</div>
{_metrics_table(page)}
</header>
<iframe id="view" title="3D view of {title}" src="viewer.html?{html.escape(_viewer_query(camera))}"></iframe>
<script>{script}</script>
</body>
</html>
"""


def _page_json(page: SharePage, steps: Sequence[str], camera: PageCamera) -> str:
    import viser

    record = {
        "title": page.title,
        "subtitle": page.subtitle,
        "cmap": page.cmap,
        "steps": [{"name": s, "start_s": i * STEP_SECONDS, "end_s": (i + 1) * STEP_SECONDS} for i, s in enumerate(steps)],
        "camera": {"position": camera.position, "look_at": camera.look_at, "up": camera.up, "fov_rad": camera.fov},
        "clouds": [
            {
                "name": c.name, "title": c.title, "caption": c.caption, "centre": c.centre, "points": int(c.points.shape[0]),
                "points_drawn": int(drawn_points(c.points.shape[0]).shape[0]),
                "has_ground_truth": c.ground_truth is not None,
                "metrics": None if c.metrics is None else {k: (float(v) if math.isfinite(float(v)) else None)
                                                           for k, v in c.metrics.items()},
            }
            for c in page.clouds
        ],
        "images": [{"title": i.title, "centre": i.centre, "size_px": list(i.image.size)} for i in page.images],
        "viser_version": viser.__version__,
        "source": {str(k): v for k, v in page.metadata.items()},
    }
    return json.dumps(record, indent=1, default=str)


def _fill_folder(page: SharePage, folder: Path) -> None:
    steps = page_steps(page)
    camera = page.camera or fit_camera(page)
    shutil.copyfile(viser_client_path(), folder / "viewer.html")
    (folder / "scene.viser").write_bytes(record_scene(page))
    (folder / "colorbar.png").write_bytes(_png(colour_bar_image(page.cmap, ticks=(0.0, 0.5, 1.0), width=320, height=44)))
    (folder / "page.json").write_text(_page_json(page, steps, camera), encoding="utf-8")
    (folder / "index.html").write_text(_index_html(page, steps, camera), encoding="utf-8")


def write_page(page: SharePage, out: str | Path) -> int:
    """Write ``page`` into the folder ``out`` (absent or empty) atomically; return its size in bytes.

    The folder is built under a temporary name beside ``out`` and renamed at
    the end, so a failure half-way leaves nothing (:func:`iag.atomic.atomic_directory`).

    Raises:
        OutputError: ``out`` is a file or a non-empty folder, or cannot be written.
    """
    out = check_page_folder(out)
    with atomic_directory(out) as folder:
        _fill_folder(page, folder)
    size = sum(p.stat().st_size for p in out.iterdir())
    log.info("wrote %s (%d files, %.2f MB)", out, len(PAGE_FILES), size / 1e6)
    return size


def page_zip(page: SharePage, folder_name: str) -> bytes:
    """The page's folder as a zip archive whose files sit under ``folder_name/`` (built in memory and a
    temporary folder; nothing stays on disk)."""
    if not folder_name or any(ch in folder_name for ch in "/\\") or folder_name in (".", ".."):
        raise InputError(f"folder name: {folder_name!r} is not a plain name")
    buffer = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="iag_page_") as tmp:
        folder = Path(tmp)
        _fill_folder(page, folder)
        with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for name in PAGE_FILES:
                archive.write(folder / name, f"{folder_name}/{name}")
    return buffer.getvalue()
