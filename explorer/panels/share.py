"""Export tab, "Interactive page": what the scene shows, as a folder of static files that opens with no Python.

The download is a zip of one folder (see :mod:`iag.render.share_page`): viser's web
client, the recorded scene, an ``index.html`` that opens it, the colour bar
and ``page.json``. Any static file server shows it (``python -m http.server``
in the folder, GitHub Pages). The scene is the one on show:

- the main view: the interaction image with its boxes, and the cloud, whose
  colours step through the prediction, the ground truth of the compared
  affordance and the error ``|prediction - ground truth|`` (one cloud that
  steps, instead of the comparison cloud beside it);
- or the study on show, laid out as in the browser (the same grid, the lead
  image, each copy's thumbnail), with the copies' labels; each prediction
  steps to its ground truth and error where one is known.

The camera starts where this tab's camera is at export time. Colours are the
tab's colour map (the continuous heatmap, also when the binary mask is on).
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np
import viser

from explorer.panels.export import export_name, main_view
from explorer.session import ClientSession
from explorer.studies.controller import study_state
from explorer.studies.layout import grid_layout
from explorer.studies.requests import Study
from explorer.studies.titles import format_seconds
from iag.render.colours import canonical_cmap
from iag.errors import IagError
from iag.render.share_page import PageCamera, PageCloud, PageImage, SharePage, metrics_line, page_zip, pair_layout

__all__ = ["browser_camera", "build_share_panel", "page_of_view"]

log = logging.getLogger(__name__)

def _metrics_line(metrics, against: str | None, labelled: bool = False) -> str:
    if metrics is None:
        return "no ground truth: the photo's affordance is unknown" if labelled and against is None else (
            "no ground truth for this cloud")
    return (f"against {against}: " if against else "") + metrics_line(metrics)


def _truth_of(cell) -> np.ndarray | None:
    """The ground truth behind a shown prediction, when it matches the drawn points."""
    grounded = cell.cell
    if grounded is None or grounded.ground_truth is None:
        return None
    truth = np.asarray(grounded.ground_truth, dtype=np.float32)
    return truth if truth.shape == (cell.points.shape[0],) else None


def _main_page(session: ClientSession, camera: PageCamera | None) -> SharePage:
    state = session.state
    study = main_view(state)
    cell = study.cells[0]
    layout = pair_layout()
    truth = _truth_of(cell)
    metrics = cell.cell.metrics if cell.cell is not None and truth is not None else None
    cloud_name = cell.name
    clouds = [PageCloud(cell.points, layout.clouds[0], cell.values, truth, title=cloud_name, caption=cell.caption,
                        name=study.title, metrics=metrics)]
    images = [PageImage(study.lead.image, study.lead_boxes, tuple(layout.images[0]), title=study.lead.name)]
    title = study.title + (f" · model {study.model}" if study.model else "")
    return SharePage(title, clouds, images, subtitle=_metrics_line(
                         metrics, state.gt_affordance(), state.cloud is not None and state.cloud.labels is not None),
                     cmap=canonical_cmap(state.colormap), camera=camera, point_size=float(state.point_size),
                     metadata={"exported_from": "iag-explore main view"})


def _study_page(session: ClientSession, study: Study, columns: int | None, camera: PageCamera | None) -> SharePage:
    state = session.state
    layout = grid_layout(len(study.cells), columns=columns, thumbnails=study.thumbnails, lead=study.lead is not None)
    # The labels as the tab's scene shows them (titles shortened to fit), when its grid is this study's.
    drawn = study_state(session).scene
    labels = [(c.title, c.caption) for c in study.cells]
    if len(drawn.cells) == len(study.cells):
        labels = [(nodes.title.text, nodes.caption.text) for nodes in drawn.cells]
    clouds, images = [], []
    for cell, centre, (title, caption) in zip(study.cells, layout.positions, labels):
        truth = _truth_of(cell) if cell.shows == "prediction" else None
        metrics = cell.cell.metrics if truth is not None else None
        clouds.append(PageCloud(cell.points, tuple(centre), cell.values, truth, title=title, caption=caption,
                                name=cell.name, metrics=metrics, same_in_every_step=cell.shows != "prediction"))
        if cell.image is not None:
            width, height = layout.thumb_size
            images.append(PageImage(cell.image.image, cell.boxes, tuple(centre + layout.thumb_offset), height, width,
                                    texture_px=256))
    if study.lead is not None:
        lead_label = drawn.lead_label.text if drawn.lead_label is not None else study.lead.name
        images.append(PageImage(study.lead.image, study.lead_boxes, tuple(layout.lead), title=lead_label))
    title = study.title + (f" · model {study.model}" if study.model else "")
    return SharePage(title, clouds, images, subtitle=f"{study.kind}, {len(study.cells)} copies",
                     cmap=canonical_cmap(state.colormap), camera=camera, point_size=float(state.point_size),
                     metadata={"exported_from": f"iag-explore study: {study.kind}"})


def browser_camera(session: ClientSession) -> PageCamera | None:
    """This tab's camera as the browser last reported it; None before it has."""
    try:
        camera = session.client.camera
        return PageCamera(tuple(camera.position), tuple(camera.look_at), tuple(camera.up_direction), float(camera.fov))
    except (AssertionError, AttributeError, IagError):  # not reported yet, or a degenerate pose
        return None


def page_of_view(session: ClientSession, camera: PageCamera | None = None) -> SharePage:
    """The :class:`~iag.render.share_page.SharePage` of what this tab shows (the study on show, else the main view).

    Raises:
        InputError: nothing is grounded yet.
    """
    studies = study_state(session)
    if studies.study is not None:
        return _study_page(session, studies.study, studies.columns, camera)
    return _main_page(session, camera)


def build_share_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    busy = threading.Lock()

    with gui.add_folder("Interactive page"):
        gui.add_markdown(
            "A zip of a folder that any static web server shows as an orbitable 3D page, no Python needed "
            "(`python -m http.server` in it, or GitHub Pages): prediction, ground truth and error as steps."
        )
        button = gui.add_button("Export interactive page", icon=viser.Icon.FILE_ZIP)
        info = gui.add_markdown("")

    @button.on_click
    def _(event) -> None:
        # GUI callbacks run in a worker thread: recording the scene here blocks no other tab.
        if not busy.acquire(blocking=False):
            session.notify("Export running", "wait for the current page to finish")
            return
        started = time.perf_counter()
        try:
            info.content = "Recording the page ..."
            page = page_of_view(session, browser_camera(session))
            name = export_name("page", ".zip")
            content = page_zip(page, name.removesuffix(".zip"))
            session.client.send_file_download(name, content, save_immediately=True)
            info.content = (f"`{name}`: {len(page.clouds)} cloud{'s' if len(page.clouds) > 1 else ''}, "
                            f"{len(content) / 1e6:.1f} MB in {format_seconds(time.perf_counter() - started)}")
        except IagError as exc:
            info.content = ""
            session.notify("Not exported", str(exc), error=True)
        finally:
            busy.release()

