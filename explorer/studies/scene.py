"""A study in the 3D scene: one node group per copy, titled, with the lead image beside the grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import viser

from iag.data.io import BoxPair

from explorer.drawing import BoxDrawing, plane_pixel_mapping
from explorer.figures import preview_image
from explorer.session import ClientSession
from explorer.inputs import ImageData
from explorer.studies.titles import TITLE_CHARS, TITLE_CHARS_WIDE
from explorer.studies.requests import Study
from explorer.studies.layout import LEAD_HEIGHT, LEAD_MAX_WIDTH, GridLayout, grid_layout
from explorer.studies.titles import fit_titles, lead_title


_PLANE_WXYZ = (0.0, 1.0, 0.0, 0.0)  # as the main view's image plane: faces a camera on +z, upright


_STUDY_ROOT = "/study"


def _texture(image: ImageData, boxes: BoxPair | None, size: int) -> np.ndarray:
    subject = boxes.subject if boxes is not None else None
    obj = boxes.object if boxes is not None else None
    return preview_image(image.image, subject, obj, max_size=size)


def _plane_size(image: ImageData, height: float, max_width: float) -> tuple[float, float]:
    width, pixels_high = image.size
    render_w = height * width / pixels_high
    if render_w > max_width:
        return max_width, max_width * pixels_high / width
    return render_w, height


@dataclass
class _CellNodes:
    cloud: viser.PointCloudHandle
    title: viser.LabelHandle
    caption: viser.LabelHandle
    thumb: viser.ImageHandle | None = None


class StudyScene:
    """The scene nodes of a study's grid, under ``/study``: a cloud, two labels and an optional thumbnail per copy."""

    def __init__(self, scene: viser.SceneApi, drawing: BoxDrawing | None = None):
        self.scene = scene
        self.drawing = drawing  # boxes can be drawn on the lead image, as on the main view's
        self.cells: list[_CellNodes] = []
        self.lead: viser.ImageHandle | None = None
        self.lead_label: viser.LabelHandle | None = None
        self.layout: GridLayout | None = None

    def clear(self) -> None:
        for nodes in self.cells:
            for handle in (nodes.cloud, nodes.title, nodes.caption, nodes.thumb):
                if handle is not None:
                    handle.remove()
        if self.lead is not None and self.drawing is not None:
            self.drawing.detach(self.lead)
        for handle in (self.lead, self.lead_label):
            if handle is not None:
                handle.remove()
        self.cells, self.lead, self.lead_label, self.layout = [], None, None, None

    def show(self, study: Study, colours: Sequence[np.ndarray], point_size: float, *, columns: int | None = None,
             new_images: bool = True) -> GridLayout:
        """Draw ``study`` (replacing what was drawn); ``new_images=False`` keeps the textures of the last draw."""
        layout = grid_layout(len(study.cells), columns=columns, thumbnails=study.thumbnails, lead=study.lead is not None)
        same_shape = (
            self.layout is not None and len(self.cells) == len(study.cells)
            and all(n.cloud.points.shape == c.points.shape for n, c in zip(self.cells, study.cells))
            and all((n.thumb is not None) == (c.image is not None) for n, c in zip(self.cells, study.cells))
            and (self.lead is not None) == (study.lead is not None)
        )
        if not same_shape:
            self.clear()
            new_images = True
        titles = fit_titles([c.title for c in study.cells], TITLE_CHARS_WIDE if study.thumbnails else TITLE_CHARS)
        for i, (cell, colour, title) in enumerate(zip(study.cells, colours, titles)):
            centre = layout.positions[i]
            title_at = tuple(centre + (0.0, 1.12, 0.0))
            caption_at = tuple(centre + (0.0, -1.08, 0.0))
            if same_shape:
                nodes = self.cells[i]
                nodes.cloud.points = cell.points
                nodes.cloud.colors = colour
                nodes.cloud.point_size = point_size
                nodes.cloud.position = tuple(centre)
                nodes.title.text, nodes.title.position = title, title_at
                nodes.caption.text, nodes.caption.position = cell.caption, caption_at
            else:
                base = f"{_STUDY_ROOT}/cell_{i:02d}"
                nodes = _CellNodes(
                    self.scene.add_point_cloud(f"{base}/cloud", cell.points, colour, point_size=point_size,
                                               point_shape="circle", position=tuple(centre)),
                    self.scene.add_label(f"{base}/title", title, position=title_at, anchor="bottom-center"),
                    self.scene.add_label(f"{base}/caption", cell.caption, position=caption_at, anchor="top-center"),
                )
                self.cells.append(nodes)
            if cell.image is not None:
                width, height = _plane_size(cell.image, layout.thumb_size[1], layout.thumb_size[0])
                at = tuple(centre + layout.thumb_offset)
                if nodes.thumb is None:
                    nodes.thumb = self.scene.add_image(
                        f"{_STUDY_ROOT}/cell_{i:02d}/thumb", _texture(cell.image, cell.boxes, 200), width, height,
                        wxyz=_PLANE_WXYZ, position=at, cast_shadow=False, receive_shadow=False,
                    )
                else:
                    if new_images:
                        nodes.thumb.image = _texture(cell.image, cell.boxes, 200)
                    nodes.thumb.render_width, nodes.thumb.render_height, nodes.thumb.position = width, height, at
        if study.lead is not None:
            name = lead_title(study.lead, TITLE_CHARS)
            width, height = _plane_size(study.lead, LEAD_HEIGHT, LEAD_MAX_WIDTH)
            at = tuple(layout.lead)
            label_at = tuple(layout.lead + (0.0, height / 2.0 + 0.12, 0.0))
            if self.lead is None:
                self.lead = self.scene.add_image(
                    f"{_STUDY_ROOT}/lead", _texture(study.lead, study.lead_boxes, 512), width, height,
                    wxyz=_PLANE_WXYZ, position=at, cast_shadow=False, receive_shadow=False,
                )
                self.lead_label = self.scene.add_label(f"{_STUDY_ROOT}/lead_label", name, position=label_at,
                                                       anchor="bottom-center")
            else:
                if new_images:
                    self.lead.image = _texture(study.lead, study.lead_boxes, 512)
                self.lead.render_width, self.lead.render_height, self.lead.position = width, height, at
                self.lead_label.text, self.lead_label.position = name, label_at
            if self.drawing is not None:
                self.drawing.attach(self.lead, plane_pixel_mapping(at, (width, height), study.lead.size), depth=at[2])
        self.layout = layout
        return layout


def main_view_nodes(session: ClientSession) -> list:
    """The main view's nodes (the boxes are children of the image plane)."""
    view = session.view
    return [view.image, view.prediction, view.compare, view.centres, view.centre, *view.labels.values()]
