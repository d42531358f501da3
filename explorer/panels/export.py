"""Export what the scene shows: a figure (PNG, PDF or SVG), the coloured points (PLY) and the heatmaps (NPZ).

"What is shown" is the study on show (:mod:`explorer.studies`) or,
without one, the main view: the image with its boxes, the prediction and the
comparison cloud. Two figure styles:

- ``paper style``: drawn on the server by :mod:`iag.render` (white
  background, the paper's grey to red or viridis, shaded points, a shared
  colour bar), one column per copy as the grid lays them out, titled with
  the copies' labels; optionally the interaction image with its boxes above
  each cloud and a ground-truth row. The clouds are seen from the browser
  camera's direction, or from a fixed view. Text is placed by the layout
  engine of ``iag-render`` (:mod:`iag.render.layout`): full titles, wrapped
  where long, never overlapping. The panel size is in screen pixels (100
  dpi); 150 or 300 dpi renders the same figure with 1.5 or 3 times the
  pixels.
- ``browser view``: the browser's own render of the 3D view
  (``client.get_render``) on white, with a title and the colour bar.

The files go to the browser as downloads; nothing is written on the
server. Their names are made here (kind of view and time), never taken
from the user.
"""

from __future__ import annotations

import io
import logging
import math
import re
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime

import numpy as np
import viser

from iag.constants import AFFORDANCES
from iag.errors import IagError, InputError
from iag.data.io import BoxPair
from iag.data.io import point_ply_bytes
from iag.render import CloudPanel, ImagePanel, TextMeasure, figure_bytes, render_columns, wrap_text
from iag.evaluation.studies import StudyCell

from explorer.colors import heat_colors
from explorer.panels.compare import compare_values
from explorer.panels.grounding import prediction_colors
from explorer.studies import (
    ShownCell,
    Study,
    cell_colours,
    format_seconds,
    grid_layout,
    study_state,
)
from explorer.scene import COMPARE_CENTRE, PREDICTION_CENTRE
from explorer.session import ClientSession
from explorer.state import ExplorerState

__all__ = [
    "FIGURE_STYLES",
    "FORMAT_CHOICES",
    "RESOLUTIONS",
    "PANEL_SIZES",
    "MAX_FIGURE_PIXELS",
    "VIEWS",
    "FigureOptions",
    "build_export_panel",
    "main_view",
    "shown",
    "view_of_camera",
    "paper_figure",
    "export_figure",
    "figure_png",
    "browser_figure",
    "browser_png",
    "ply_bytes",
    "npz_bytes",
    "export_name",
]

log = logging.getLogger(__name__)

FIGURE_STYLES: tuple[str, ...] = ("paper style", "browser view")
FORMAT_CHOICES: dict[str, str] = {"PNG": "png", "PDF": "pdf", "SVG": "svg"}  # the Format dropdown -> file type
RESOLUTIONS: dict[str, int] = {"150 dpi": 150, "300 dpi": 300}
PANEL_SIZES: tuple[int, ...] = tuple(range(120, 481, 40))  # the Panel size slider's values, screen pixels
SCREEN_DPI = 100  # the panel size is in pixels at this many per inch
MAX_FIGURE_PIXELS = 64_000_000  # bounds an export's memory (the canvas alone is 4 bytes a pixel)
_SUPERSAMPLE_UP_TO_PX = 480  # larger cloud panels are sharp enough without supersampling (and 4x cheaper)
VIEWS: dict[str, tuple[float, float] | None] = {
    "the browser's camera": None,
    "three-quarter (20, -45)": (20.0, -45.0),
    "front (5, 0)": (5.0, 0.0),
}
_RENDER_TIMEOUT_S = 20.0
BROWSER_HEAD_PX, BROWSER_FOOT_PX = 34, 76  # title above and colour bar below a browser view
BROWSER_MIN_WIDTH_PX = 480


# --------------------------------------------------------------------- what is shown


def main_view(state: ExplorerState, compare: tuple[np.ndarray | None, str] = (None, "")) -> Study:
    """The main view as a :class:`Study` of kind ``"pair"``: the prediction, then the comparison cloud if shown.

    Raises:
        InputError: nothing is grounded yet.
    """
    result, prepared = state.current_result(), state.prepared
    with state.lock:
        image, cloud, subject, obj = state.image, state.cloud, state.boxes["subject"], state.boxes["object"]
    if result is None or prepared is None or image is None or cloud is None:
        raise InputError("nothing to export yet: choose an image and a cloud first")
    grounding = result.grounding
    truth = state.ground_truth()
    metrics = state.metrics()
    affordance, probability = grounding.top[0]
    cell = StudyCell(cloud.name, prepared.points, grounding.heatmap, affordance, float(probability), cloud.object_class,
                     truth, metrics, grounding)
    caption = f"{affordance} {100 * probability:.0f}%" + (f" · SIM {metrics['SIM']:.2f}" if metrics else "")
    points = prepared.normalised
    cells = [ShownCell(cloud.name, f"prediction ({result.model})", caption, points, grounding.heatmap, "prediction", cell)]
    values, label = compare
    if values is not None:
        shows = "ground truth" if label.startswith("ground truth") else "error"
        cells.append(ShownCell(label, label, "", points, np.asarray(values, dtype=np.float32), shows, None))
    boxes = BoxPair(object=obj, subject=subject) if obj is not None else None
    return Study("pair", f"{image.name} on {cloud.name}", result.model, tuple(cells), image, boxes,
                 result.seconds, result.seconds)


def shown(session: ClientSession) -> tuple[Study, np.ndarray, list[np.ndarray]]:
    """The study on show (else the main view), its copies' centres ``[C, 3]`` and colours as the scene has them."""
    studies, state = study_state(session), session.state
    study = studies.study
    if study is not None:
        layout = grid_layout(len(study.cells), columns=studies.columns, thumbnails=study.thumbnails,
                             lead=study.lead is not None)
        return study, layout.positions, [cell_colours(cell, state) for cell in study.cells]
    study = main_view(state, compare_values(session))
    colours = [prediction_colors(session)]
    if len(study.cells) > 1:
        colours.append(heat_colors(study.cells[1].values, state.colormap))
    positions = np.stack([PREDICTION_CENTRE, COMPARE_CENTRE][: len(study.cells)]).astype(np.float64)
    return study, positions, colours


def view_of_camera(position: Sequence[float], look_at: Sequence[float]) -> tuple[float, float]:
    """``(elevation, azimuth)`` in degrees (:mod:`iag.render`'s convention) of a camera at ``position`` looking at ``look_at``."""
    toward = np.asarray(position, dtype=np.float64) - np.asarray(look_at, dtype=np.float64)
    length = float(np.linalg.norm(toward))
    if not math.isfinite(length) or length == 0.0:
        return (20.0, -45.0)
    x, y, z = toward / length
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, y))))
    return (max(-85.0, min(85.0, elevation)), math.degrees(math.atan2(x, z)))


# --------------------------------------------------------------------- figures


def _render_cmap(colormap: str) -> str:
    return "paper" if colormap == "grey-red" else colormap


def paper_figure(
    study: Study,
    *,
    colormap: str = "grey-red",
    view: tuple[float, float] = (20.0, -45.0),
    image_beside: bool = False,
    truth_row: bool = False,
    columns: int | None = None,
    panel_size: int = 240,
    dpi: int = SCREEN_DPI,
):
    """A figure of ``study`` in the paper's style (a matplotlib Figure, see :func:`iag.render.render_columns`).

    One column per copy, titled with its full label (wrapped, or its
    ``(detail)`` moved to the row label, by :mod:`iag.render.layout`) and
    captioned with its prediction. Copies with their own image (one cloud,
    many images) have it above them; the study's one image stands left of
    the first band, or above every cloud with ``image_beside``. ``truth_row`` adds the ground truth
    under each prediction that has one (ground-truth copies are then left out).
    ``panel_size`` is a panel's side in screen pixels (:data:`SCREEN_DPI`);
    at ``dpi`` the figure has ``dpi / SCREEN_DPI`` times the pixels, laid out
    the same.

    Raises:
        InputError: nothing to draw, or panels of more than
            :data:`MAX_FIGURE_PIXELS` in all.
    """
    cells = [c for c in study.cells if not (truth_row and c.shows == "ground truth")]
    if not cells:
        raise InputError("figure: nothing to draw")
    lead_image = study.lead is not None
    image_row = any(c.image is not None for c in cells) or (lead_image and image_beside)
    truth = truth_row and any(c.cell is not None and c.cell.ground_truth is not None for c in cells)
    samples = []
    for cell in cells:
        panels = []
        if image_row:
            if cell.image is not None:
                panels.append(ImagePanel(cell.image.image, cell.boxes))
            elif lead_image and image_beside:
                panels.append(ImagePanel(study.lead.image, study.lead_boxes))
            else:
                panels.append(None)
        panels.append(CloudPanel(cell.points, cell.values, title=cell.caption or None))
        if truth:
            known = cell.cell is not None and cell.cell.ground_truth is not None
            panels.append(CloudPanel(cell.points, cell.cell.ground_truth) if known else None)
        samples.append(panels)
    depth = len(samples[0])
    lead = None
    if lead_image and not image_beside:
        lead = [None] * depth
        lead[1 if image_row else 0] = ImagePanel(study.lead.image, study.lead_boxes)
    row_titles = None
    if depth > 1:
        row_titles = (["image"] if image_row else []) + ["prediction"] + (["ground truth"] if truth else [])
    width = columns or grid_layout(len(cells), thumbnails=image_row, lead=lead is not None).columns
    scale = dpi / SCREEN_DPI
    pixels = int(round(panel_size * scale))
    band = min(width, len(samples))  # samples a band, as render_columns lays them out
    grid_rows, grid_columns = math.ceil(len(samples) / band) * depth, band + (lead is not None)
    if grid_rows * grid_columns * pixels * pixels > MAX_FIGURE_PIXELS:  # the panels alone, before any text
        raise InputError(
            f"figure: {grid_rows} x {grid_columns} panels of {pixels} px would exceed "
            f"{MAX_FIGURE_PIXELS / 1e6:.0f} megapixels; choose a smaller panel size or resolution"
        )
    return render_columns(
        samples,
        row_titles=row_titles,
        column_titles=[c.title for c in cells],
        cols=width,
        lead=lead,
        lead_title=_image_title(study.lead) if lead is not None else "",
        cmap=_render_cmap(colormap),
        view=view,
        panel_size=pixels,
        gap=int(round(6 * scale)),
        dpi=int(dpi),
        supersample=2 if pixels <= _SUPERSAMPLE_UP_TO_PX else 1,
        colorbar_label="heatmap",
    )


def _image_title(image) -> str:
    """A dataset image as ``Class · affordance`` (what its long PIAD name says), any other by its name."""
    if image.object_class and image.affordance:
        return f"{image.object_class} · {image.affordance}"
    return image.name


@dataclass(frozen=True)
class FigureOptions:
    """What the Export tab's figure controls ask for (see :func:`export_figure`)."""

    colormap: str = "grey-red"
    view: tuple[float, float] = (20.0, -45.0)
    image_beside: bool = False
    truth_row: bool = False
    columns: int | None = None  # the study grid's columns; None: automatic
    panel_size: int = 240  # screen pixels, one of PANEL_SIZES
    dpi: int = 150  # one of RESOLUTIONS
    fmt: str = "png"  # one of FORMAT_CHOICES' values


def export_figure(study: Study, options: FigureOptions) -> tuple[bytes, object]:
    """The paper-style figure of ``study`` as the Export tab downloads it: ``(file bytes, the Figure)``."""
    if options.dpi not in RESOLUTIONS.values():
        raise InputError(f"resolution: {options.dpi} dpi, expected one of {', '.join(RESOLUTIONS)}")
    figure = paper_figure(
        study, colormap=options.colormap, view=options.view, image_beside=options.image_beside,
        truth_row=options.truth_row, columns=options.columns, panel_size=options.panel_size, dpi=options.dpi,
    )
    return figure_bytes(figure, options.fmt), figure


def figure_note(figure, fmt: str) -> str:
    """``"PNG 1234x567 px, 300 dpi (4.1 x 1.9 in)"``: what was exported, for the panel."""
    inches = figure.get_size_inches()
    width, height = (int(round(v * figure.dpi)) for v in inches)
    size = f"{width}x{height} px, {figure.dpi:.0f} dpi" if fmt == "png" else f"{figure.dpi:.0f} dpi images"
    return f"{fmt.upper()} {size} ({inches[0]:.1f} x {inches[1]:.1f} in)"


def figure_png(figure) -> bytes:
    """The figure as PNG bytes, at its own pixel size."""
    return figure_bytes(figure, "png")


def _crop_to_content(pixels: np.ndarray, margin: int = 24) -> np.ndarray:
    """``pixels [H, W, 3]`` cut to what is not white, ``margin`` pixels around it (all of it when blank)."""
    ink = (pixels < 250).any(axis=2)
    rows, cols = np.flatnonzero(ink.any(axis=1)), np.flatnonzero(ink.any(axis=0))
    if rows.size == 0:
        return pixels
    top, bottom = max(0, rows[0] - margin), min(pixels.shape[0], rows[-1] + 1 + margin)
    left, right = max(0, cols[0] - margin), min(pixels.shape[1], cols[-1] + 1 + margin)
    return pixels[top:bottom, left:right]


def browser_png(render: np.ndarray, title: str, colormap: str = "grey-red", *, crop: bool = True) -> bytes:
    """:func:`browser_figure` as PNG bytes."""
    return figure_png(browser_figure(render, title, colormap, crop=crop))


def browser_figure(render: np.ndarray, title: str, colormap: str = "grey-red", *, crop: bool = True):
    """The browser's render ``[H, W, 3 or 4]`` uint8 (transparent: white), cut to its content
    (``crop``), with ``title`` above and the colour bar below, as a matplotlib Figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap, Normalize
    from matplotlib.figure import Figure

    pixels = np.asarray(render)
    if pixels.ndim != 3 or pixels.shape[2] not in (3, 4) or pixels.dtype != np.uint8:
        raise InputError(f"render: expected an image [H, W, 3 or 4] uint8, got {list(pixels.shape)} {pixels.dtype}")
    if pixels.shape[2] == 4:
        alpha = pixels[:, :, 3:4].astype(np.float64) / 255.0
        pixels = np.rint(pixels[:, :, :3] * alpha + 255.0 * (1.0 - alpha)).astype(np.uint8)
    if crop:
        pixels = _crop_to_content(pixels)
    if pixels.shape[1] < BROWSER_MIN_WIDTH_PX:  # room for the title and the colour bar
        pad = BROWSER_MIN_WIDTH_PX - pixels.shape[1]
        pixels = np.pad(pixels, ((0, 0), (pad // 2, pad - pad // 2), (0, 0)), constant_values=255)
    height, width = pixels.shape[:2]
    dpi = 100
    # A long title wraps (as a paper-style one does), and the head grows to hold it.
    measure = TextMeasure(dpi)
    title = "\n".join(wrap_text(title, width - 24, 11, measure))
    head, foot = max(BROWSER_HEAD_PX, int(round(measure.size(title, 11)[1] + 16))), BROWSER_FOOT_PX
    total = height + head + foot
    figure = Figure(figsize=(width / dpi, total / dpi), dpi=dpi, facecolor="white")
    FigureCanvasAgg(figure)
    axes = figure.add_axes((0.0, foot / total, 1.0, height / total))
    axes.imshow(pixels, interpolation="nearest", aspect="auto")
    axes.set_axis_off()
    figure.text(0.5, 1.0 - head / 2 / total, title, ha="center", va="center", multialignment="center", fontsize=11,
                parse_math=False)
    bar_w = min(0.6, 360.0 / width)
    cax = figure.add_axes(((1.0 - bar_w) / 2, 44.0 / total, bar_w, 12.0 / total))  # its label clear of the edge
    ramp = ListedColormap(heat_colors(np.linspace(0.0, 1.0, 256), colormap) / 255.0)
    bar = figure.colorbar(ScalarMappable(norm=Normalize(0.0, 1.0), cmap=ramp), cax=cax, orientation="horizontal")
    bar.set_label("heatmap", fontsize=9)
    bar.ax.tick_params(labelsize=8)
    return figure


# --------------------------------------------------------------------- points and heatmaps


def ply_bytes(study: Study, positions: np.ndarray, colours: Sequence[np.ndarray]) -> bytes:
    """A binary PLY of every copy as shown: ``x y z`` (scene coordinates), ``red green blue``,
    the colour's ``value`` and the copy index ``cell``; a comment names each copy."""
    cells = study.cells
    xyz = np.concatenate([np.zeros((0, 3))] + [c.points.astype(np.float64) + np.asarray(centre, dtype=np.float64)
                                               for c, centre in zip(cells, positions)])
    rgb = np.concatenate([np.zeros((0, 3), np.uint8)] + [np.asarray(colour, np.uint8) for colour in colours[: len(cells)]])
    values = np.concatenate([np.zeros(0, np.float32)] + [np.asarray(c.values, dtype=np.float32) for c in cells])
    cell = np.concatenate([np.zeros(0, np.int32)] + [np.full(c.points.shape[0], i, dtype=np.int32) for i, c in enumerate(cells)])
    comments = [f"iag-explore {study.kind}: {study.title}"]
    comments += [f"cell {i}: {c.title} ({c.shows})" for i, c in enumerate(study.cells)]
    return point_ply_bytes(xyz, rgb, {"value": (values, "float"), "cell": (cell, "int")}, comments)


def npz_bytes(study: Study, positions: np.ndarray) -> bytes:
    """An NPZ of what is shown (loads without pickle).

    Per copy ``i``: ``points_i [N, 3]`` as grounded (the file's coordinates,
    corrupted for robustness), ``shown_i [N, 3]`` in the scene, ``values_i [N]``
    what the colours show, ``ground_truth_i [N]`` where known. Per study:
    ``names``, ``titles``, ``shows`` [C] str; ``top1`` [C] str (empty for a
    ground-truth copy); ``probability``, ``sim`` [C] (NaN when unknown);
    ``probabilities`` [C, 17] (rows of NaN for ground-truth copies);
    ``affordances`` [17] their order; ``kind``, ``title``, ``model``, ``image``.
    """
    arrays: dict[str, np.ndarray] = {}
    count = len(study.cells)
    probabilities = np.full((count, len(AFFORDANCES)), np.nan, dtype=np.float32)
    probability = np.full(count, np.nan, dtype=np.float32)
    sim = np.full(count, np.nan, dtype=np.float32)
    top1 = []
    for i, (cell, centre) in enumerate(zip(study.cells, positions)):
        grounded = cell.cell
        raw = grounded.points if grounded is not None else cell.points
        arrays[f"points_{i}"] = np.asarray(raw, dtype=np.float32)
        arrays[f"shown_{i}"] = (cell.points.astype(np.float64) + np.asarray(centre)).astype(np.float32)
        arrays[f"values_{i}"] = np.asarray(cell.values, dtype=np.float32)
        if grounded is not None:
            probabilities[i] = grounded.grounding.probabilities
            probability[i] = grounded.probability
            sim[i] = np.nan if grounded.sim is None else grounded.sim
            top1.append(grounded.affordance)
            if grounded.ground_truth is not None:
                arrays[f"ground_truth_{i}"] = np.asarray(grounded.ground_truth, dtype=np.float32)
        else:
            top1.append("")
            if cell.shows == "ground truth":
                arrays[f"ground_truth_{i}"] = np.asarray(cell.values, dtype=np.float32)
    arrays.update(
        names=np.array([c.name for c in study.cells], dtype=str),
        titles=np.array([c.title for c in study.cells], dtype=str),
        shows=np.array([c.shows for c in study.cells], dtype=str),
        top1=np.array(top1, dtype=str),
        probability=probability,
        sim=sim,
        probabilities=probabilities,
        affordances=np.array(AFFORDANCES, dtype=str),
        kind=np.array(study.kind),
        title=np.array(study.title),
        model=np.array(study.model),
        image=np.array(study.lead.name if study.lead is not None else ""),
    )
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def export_name(kind: str, suffix: str, when: datetime | None = None) -> str:
    """``iag_<kind>_<YYYYmmdd-HHMMSS><suffix>``: made from the view's kind and the time only."""
    slug = re.sub(r"[^a-z0-9]+", "-", kind.lower()).strip("-") or "view"
    return f"iag_{slug}_{(when or datetime.now()).strftime('%Y%m%d-%H%M%S')}{suffix}"


# --------------------------------------------------------------------- the panel


def build_export_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    state, client = session.state, session.client
    busy = threading.Lock()

    with gui.add_folder("Export"):
        gui.add_markdown("Downloads what the scene shows: the study, or else the main view.")
        style = gui.add_dropdown(
            "Figure", FIGURE_STYLES, hint="paper style: drawn on the server; browser view: this tab's 3D view"
        )
        file_format = gui.add_dropdown("Format", tuple(FORMAT_CHOICES), hint="PNG, or PDF / SVG with vector text")
        resolution = gui.add_dropdown(
            "Resolution", tuple(RESOLUTIONS), hint="paper style: pixels per inch of the clouds and images (the layout stays)"
        )
        view = gui.add_dropdown("View", tuple(VIEWS), hint="paper style: the direction the clouds are seen from")
        beside = gui.add_checkbox("Image beside each cloud", False, hint="paper style: the image with its boxes above each cloud")
        truth = gui.add_checkbox("Ground-truth row", False, hint="paper style: the truth under each prediction that has one")
        size = gui.add_slider(
            "Panel size (px)", PANEL_SIZES[0], PANEL_SIZES[-1], PANEL_SIZES[1] - PANEL_SIZES[0], 240,
            hint="paper style: a panel's side on screen (100 dpi); the file has resolution / 100 times the pixels",
        )
        figure_button = gui.add_button("Export figure", icon=viser.Icon.DOWNLOAD)
        ply_button = gui.add_button("Export .ply (coloured points)", icon=viser.Icon.FILE_DOWNLOAD)
        npz_button = gui.add_button("Export .npz (heatmaps)", icon=viser.Icon.FILE_DOWNLOAD)
        info = gui.add_markdown("")

    def chosen_view() -> tuple[float, float]:
        fixed = VIEWS[view.value]
        if fixed is not None:
            return fixed
        try:
            camera = client.camera
            return view_of_camera(camera.position, camera.look_at)
        except Exception:  # the browser has not reported its camera yet
            return (20.0, -45.0)

    def figure_file() -> tuple[bytes, str, str, str]:
        study, _, _ = shown(session)
        fmt = FORMAT_CHOICES[file_format.value]
        if style.value == "paper style":
            studies = study_state(session)
            options = FigureOptions(
                colormap=state.colormap, view=chosen_view(), image_beside=bool(beside.value), truth_row=bool(truth.value),
                columns=studies.columns if studies.study is not None else None, panel_size=int(size.value),
                dpi=RESOLUTIONS[resolution.value], fmt=fmt,
            )
            content, figure = export_figure(study, options)
            return content, fmt, f"paper style, {figure_note(figure, fmt)}", study.kind
        camera = client.camera
        width, height = int(camera.image_width), int(camera.image_height)
        if width < 16 or height < 16:
            raise InputError("browser view: this tab has not reported the size of its 3D view yet")
        render = client.get_render(height, width, transport_format="png", timeout=_RENDER_TIMEOUT_S)
        title = study.title + (f" · model {study.model}" if study.model else "")
        figure = browser_figure(render, title, state.colormap)
        return figure_bytes(figure, fmt), fmt, f"browser view, {figure_note(figure, fmt)}", study.kind

    def export(what: str, make) -> None:
        # GUI callbacks run in a worker thread, so waiting for the browser's render here is fine.
        if not busy.acquire(blocking=False):
            session.notify("Export running", "wait for the current export to finish")
            return
        started = time.perf_counter()
        try:
            info.content = f"Exporting the {what} ..."
            content, suffix, note, kind = make()
            name = export_name("main view" if kind == "pair" else kind, suffix)
            client.send_file_download(name, content, save_immediately=True)
            info.content = f"`{name}`: {note}, {len(content) / 1024:.0f} KB in {format_seconds(time.perf_counter() - started)}"
        except IagError as exc:
            info.content = ""
            session.notify("Not exported", str(exc), error=True)
        except TimeoutError:
            info.content = ""
            session.notify("Not exported", f"the browser did not send its view within {_RENDER_TIMEOUT_S:.0f} s", error=True)
        finally:
            busy.release()

    # Each returns (bytes, suffix, a note for the panel, the kind of view exported).
    def make_figure() -> tuple[bytes, str, str, str]:
        content, fmt, note, kind = figure_file()
        return content, f".{fmt}", note, kind

    def make_ply() -> tuple[bytes, str, str, str]:
        study, positions, colours = shown(session)
        points = sum(c.points.shape[0] for c in study.cells)
        return ply_bytes(study, positions, colours), ".ply", f"{points:,} points", study.kind

    def make_npz() -> tuple[bytes, str, str, str]:
        study, positions, _ = shown(session)
        return npz_bytes(study, positions), ".npz", f"{len(study.cells)} heatmaps", study.kind

    @figure_button.on_click
    def _(event) -> None:
        export("figure", make_figure)

    @ply_button.on_click
    def _(event) -> None:
        export("points", make_ply)

    @npz_button.on_click
    def _(event) -> None:
        export("heatmaps", make_npz)
