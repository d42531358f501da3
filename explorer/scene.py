"""One client's 3D scene: the image as a plane, the predicted cloud, the comparison cloud.

Layout (world units; +y up, the camera looks along -z)::

    [ interaction image ]   [ prediction ]   [ ground truth | error ]
          x = -2.6               x = 0                x = +2.6

Clouds are drawn in the network's normalised coordinates (the mean point at
the origin, the farthest point at distance 1). The image plane's local frame
is that of its pixels: x to the right, y down, origin at the centre; the boxes
and the 4x4 object regions are line segments in that frame.
"""

from __future__ import annotations

import numpy as np
import viser
from PIL import Image

from iag.render.colours import HEATMAP_LOW

from explorer.figures import OBJECT_COLOR, REGION_COLOR, SELECTED_COLOR, SUBJECT_COLOR

__all__ = ["SceneView", "IMAGE_CENTRE", "PREDICTION_CENTRE", "COMPARE_CENTRE"]

IMAGE_CENTRE = np.array([-2.6, 0.0, 0.0])
PREDICTION_CENTRE = np.array([0.0, 0.0, 0.0])
COMPARE_CENTRE = np.array([2.6, 0.0, 0.0])
# Rotation by pi about x: the plane's local x is world +x, local y (down) world -y,
# and local +z (the viewing direction) world -z, so the image faces a camera on +z.
_PLANE_WXYZ = (0.0, 1.0, 0.0, 0.0)
_PLANE_HEIGHT = 2.0
_PLANE_MAX_WIDTH = 2.4
_PLANE_TEXTURE_SIZE = 768  # longest side sent to the browser
_LIFT = 0.004  # boxes float this far in front of the image (towards the camera: local -z)
_BOX_THICKNESS = 0.018
_REGION_THICKNESS = 0.006


def _rectangle_segments(boxes: np.ndarray) -> np.ndarray:
    """``[4K, 2, 3]`` the edges of ``boxes [K, 4]`` (x1, y1, x2, y2) at z = -_LIFT."""
    segments = []
    for x1, y1, x2, y2 in boxes:
        corners = [(x1, y1), (x2, y1), (x2, y2), (x1, y2)]
        for a, b in zip(corners, corners[1:] + corners[:1]):
            segments.append([(a[0], a[1], -_LIFT), (b[0], b[1], -_LIFT)])
    return np.asarray(segments, dtype=np.float32).reshape(-1, 2, 3)


class SceneView:
    """The scene nodes of one client and the image-pixel geometry of the plane."""

    def __init__(self, scene: viser.SceneApi):
        self.scene = scene
        self.image_size: tuple[int, int] = (4, 3)
        self.render_size = (_PLANE_HEIGHT * 4 / 3, _PLANE_HEIGHT)
        self.image = scene.add_image(
            "/image",
            np.full((3, 4, 3), 235, dtype=np.uint8),
            self.render_size[0],
            self.render_size[1],
            wxyz=_PLANE_WXYZ,
            position=tuple(IMAGE_CENTRE),
            cast_shadow=False,
            receive_shadow=False,
        )
        self._box_nodes: dict[str, viser.LineSegmentsHandle] = {}
        empty = np.zeros((1, 3), dtype=np.float32)
        self.prediction = scene.add_point_cloud(
            "/prediction", empty, HEATMAP_LOW, point_size=0.03, point_shape="circle", position=tuple(PREDICTION_CENTRE)
        )
        self.compare = scene.add_point_cloud(
            "/compare",
            empty,
            HEATMAP_LOW,
            point_size=0.03,
            point_shape="circle",
            position=tuple(COMPARE_CENTRE),
            visible=False,
        )
        self.centres = self._add_centres(empty, np.array(SELECTED_COLOR, dtype=np.uint8), visible=False)
        self.centre = scene.add_icosphere("/centre", radius=0.09, color=SELECTED_COLOR, cast_shadow=False, visible=False)
        self.labels = {
            "image": scene.add_label("/labels/image", "interaction image", position=(IMAGE_CENTRE[0], 1.25, 0.0)),
            "prediction": scene.add_label("/labels/prediction", "prediction", position=(PREDICTION_CENTRE[0], 1.25, 0.0)),
            "compare": scene.add_label("/labels/compare", "ground truth", position=(COMPARE_CENTRE[0], 1.25, 0.0), visible=False),
        }

    # -- image plane -------------------------------------------------------

    def show_image(self, image: Image.Image) -> None:
        """Put ``image`` on the plane (scaled down for the browser; the pixel frame stays the original's)."""
        width, height = image.size
        self.image_size = (int(width), int(height))
        render_height = _PLANE_HEIGHT
        render_width = render_height * width / height
        if render_width > _PLANE_MAX_WIDTH:
            render_width, render_height = _PLANE_MAX_WIDTH, _PLANE_MAX_WIDTH * height / width
        self.render_size = (render_width, render_height)
        scale = min(1.0, _PLANE_TEXTURE_SIZE / max(width, height))
        texture = image
        if scale < 1.0:
            texture = image.resize((max(1, round(width * scale)), max(1, round(height * scale))), Image.BILINEAR)
        self.image.image = np.asarray(texture.convert("RGB"))
        self.image.render_width = render_width
        self.image.render_height = render_height
        self.labels["image"].position = (IMAGE_CENTRE[0], render_height / 2 + 0.25, 0.0)

    def pixel_to_local(self, boxes: np.ndarray) -> np.ndarray:
        """Image pixels ``[..., 2k]`` (x, y pairs) to the plane's local frame."""
        width, height = self.image_size
        rw, rh = self.render_size
        out = np.asarray(boxes, dtype=np.float64).copy()
        out[..., 0::2] = (out[..., 0::2] / width - 0.5) * rw
        out[..., 1::2] = (out[..., 1::2] / height - 0.5) * rh
        return out

    def world_to_pixel(self, point: np.ndarray) -> tuple[float, float]:
        """A world point on (or projected onto) the plane, in image pixels (may lie outside the image)."""
        local_x = point[0] - IMAGE_CENTRE[0]
        local_y = -(point[1] - IMAGE_CENTRE[1])
        width, height = self.image_size
        rw, rh = self.render_size
        return ((local_x / rw + 0.5) * width, (local_y / rh + 0.5) * height)

    def ray_to_pixel(self, origin: np.ndarray, direction: np.ndarray) -> tuple[float, float] | None:
        """Where the ray ``origin + t * direction`` crosses the image's plane, in pixels; None if it does not."""
        origin = np.asarray(origin, dtype=np.float64)
        direction = np.asarray(direction, dtype=np.float64)
        if abs(direction[2]) < 1e-9:
            return None
        t = (IMAGE_CENTRE[2] - origin[2]) / direction[2]
        if t <= 0:
            return None
        return self.world_to_pixel(origin + t * direction)

    def pixel_to_world(self, x: float, y: float) -> np.ndarray:
        """Image pixel ``(x, y)`` to the world point on the plane."""
        width, height = self.image_size
        rw, rh = self.render_size
        return np.array([IMAGE_CENTRE[0] + (x / width - 0.5) * rw, IMAGE_CENTRE[1] - (y / height - 0.5) * rh, IMAGE_CENTRE[2]])

    def show_boxes(
        self,
        subject: tuple[float, float, float, float] | None,
        object_box: tuple[float, float, float, float] | None,
        regions: np.ndarray | None = None,
        selected_region: int | None = None,
    ) -> None:
        """Draw the boxes (and the 4x4 object regions) on the plane; None hides one."""
        wanted = {
            "subject": (None if subject is None else np.asarray([subject]), SUBJECT_COLOR, _BOX_THICKNESS),
            "object": (None if object_box is None else np.asarray([object_box]), OBJECT_COLOR, _BOX_THICKNESS),
            "regions": (regions, REGION_COLOR, _REGION_THICKNESS),
            "selected": (
                None if regions is None or selected_region is None else regions[selected_region : selected_region + 1],
                SELECTED_COLOR,
                _BOX_THICKNESS,
            ),
        }
        for name, (boxes, colour, thickness) in wanted.items():
            node = self._box_nodes.get(name)
            if boxes is None:
                if node is not None:
                    node.visible = False
                continue
            segments = _rectangle_segments(self.pixel_to_local(boxes)).astype(np.float32)
            if node is None or node.points.shape != segments.shape:
                if node is not None:
                    node.remove()
                self._box_nodes[name] = self.scene.add_line_segments(
                    f"/image/{name}", segments, colour, thickness=thickness
                )
            else:
                node.points = segments
                node.visible = True

    # -- clouds ------------------------------------------------------------

    def show_prediction(self, points: np.ndarray, colors: np.ndarray, point_size: float) -> None:
        """Points ``[N, 3]`` with colours ``[N, 3]`` uint8; replaces the node when N changes."""
        self.prediction = self._update_cloud(self.prediction, "/prediction", points, colors, point_size, PREDICTION_CENTRE, True)

    def show_compare(self, points: np.ndarray | None, colors: np.ndarray | None, point_size: float, label: str = "") -> None:
        """The comparison cloud beside the prediction; None hides it."""
        if points is None or colors is None:
            self.compare.visible = False
            self.labels["compare"].visible = False
            return
        self.compare = self._update_cloud(self.compare, "/compare", points, colors, point_size, COMPARE_CENTRE, True)
        self.labels["compare"].text = label
        self.labels["compare"].visible = True

    def _update_cloud(self, node, name, points, colors, point_size, position, visible):
        points = np.asarray(points, dtype=np.float32)
        if node.points.shape[0] != points.shape[0]:
            # Another number of points: a new node of the same name replaces the old one.
            return self.scene.add_point_cloud(
                name, points, colors, point_size=point_size, point_shape="circle", position=tuple(position), visible=visible
            )
        node.points = points
        node.colors = colors
        node.point_size = point_size
        node.visible = visible
        return node

    def _add_centres(self, centres: np.ndarray, colors: np.ndarray, visible: bool = True) -> viser.PointCloudHandle:
        return self.scene.add_point_cloud(
            "/centres",
            np.asarray(centres, dtype=np.float32),
            colors,
            point_size=0.075,
            point_shape="circle",
            point_shading="flat",
            position=tuple(PREDICTION_CENTRE),
            visible=visible,
        )

    def show_centres(self, centres: np.ndarray | None, colors: np.ndarray | None, selected: np.ndarray | None) -> None:
        """The 64 sa3 centres coloured (e.g. by a column of phi), and one highlighted centre; None hides."""
        if centres is None or colors is None:
            self.centres.visible = False
        else:
            if self.centres.points.shape[0] != centres.shape[0]:
                self.centres = self._add_centres(centres, colors)
            else:
                self.centres.points = np.asarray(centres, dtype=np.float32)
                self.centres.colors = colors
                self.centres.visible = True
        if selected is None:
            self.centre.visible = False
        else:
            self.centre.position = tuple(float(v) for v in PREDICTION_CENTRE + np.asarray(selected, dtype=np.float64))
            self.centre.visible = True
