"""Dataset browser: filter by split, object class and affordance; pick an image and a cloud.

A dataset image comes with its own boxes; the cloud list holds the clouds of
the image's class, its test pair first. Files are read when picked (and
cached). Below the lists, a preview of the current image (from the dataset
or uploaded) with the subject box in yellow and the object box in red.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from iag.errors import IagError

from explorer.catalog import ALL, LIST_SPLITS, CloudItem, ImageItem
from explorer.figures import object_regions, preview_image
from explorer.orientation import source_key
from explorer.panels import escape_markdown, user_event
from explorer.session import ClientSession

__all__ = ["build_dataset_panel", "MAX_LISTED", "PairOpener"]

log = logging.getLogger(__name__)

MAX_LISTED = 400  # most images a list shows; narrow the filters for the rest
PAIR_MARK = " (test pair)"


@dataclass(frozen=True)
class PairOpener:
    """How another panel (Results) opens a dataset pair in the main view: ``open(image, cloud)``, as the lists do.

    The Dataset panel shares it as the tab's one ``PairOpener`` (``session.panel_data.get(PairOpener)``).
    """

    open: Callable[[ImageItem, CloudItem | None], None]


def build_dataset_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    """The dataset folder and the image preview; picks the first test image to start with."""
    state, context = session.state, session.context
    catalog = context.catalog

    with gui.add_folder("Dataset"):
        if catalog is None:
            gui.add_markdown("No dataset is open: upload an image and a point cloud below.")
        else:
            gui.add_markdown(
                f"**{escape_markdown(catalog.root.name)}** / {catalog.setting}: "
                f"{len(catalog.images)} images, {len(catalog.clouds)} clouds"
                + (f" ({catalog.skipped} unreadable entries left out)" if catalog.skipped else "")
            )
            first_split = "Test" if any(item.split == "Test" for item in catalog.images) else ALL
            split = gui.add_dropdown("Split", (ALL, *LIST_SPLITS), initial_value=first_split)
            object_class = gui.add_dropdown("Object", (ALL, *catalog.object_classes(first_split)))
            affordance = gui.add_dropdown("Affordance", (ALL, *catalog.affordances(first_split)))
            image_list = gui.add_dropdown("Image", ("(none)",))
            listed = gui.add_markdown("")
            cloud_list = gui.add_dropdown("Point cloud", ("(none)",))
            keep_cloud = gui.add_checkbox(
                "Keep the cloud", False, hint="when the image changes (otherwise each image brings its pair)"
            )
            reload = gui.add_button("Show the chosen image and cloud", icon=viser.Icon.RESTORE, hint="e.g. after an upload")
    preview = gui.add_image(np.full((120, 160, 3), 240, dtype=np.uint8), label="Image and boxes (yellow: subject, red: object)")

    if catalog is not None:
        syncing = [False]  # True while the server rewrites the lists (their callbacks then do nothing)
        clouds_shown: dict[str, CloudItem] = {}

        def refill_lists() -> None:
            """Options of the lists for the current filters (their callbacks do nothing meanwhile)."""
            syncing[0] = True
            try:
                classes = catalog.object_classes(split.value)
                object_class.options = (ALL, *classes)
                affordance.options = (ALL, *catalog.affordances(split.value, object_class.value))
                found = catalog.filter_images(split.value, object_class.value, affordance.value)
                names = [item.name for item in found[:MAX_LISTED]] or ["(none)"]
                image_list.options = names
                more = f", the first {MAX_LISTED} listed: narrow the filters" if len(found) > MAX_LISTED else ""
                listed.content = f"{len(found)} image(s) match{more}"
            finally:
                syncing[0] = False

        def refill_images() -> None:
            """Options of the lists after a filter change; then the (maybe new) image is chosen."""
            refill_lists()
            choose_image(image_list.value)

        def open_pair(image: ImageItem, cloud: CloudItem | None = None) -> None:
            """Choose ``image`` (and ``cloud``) as a user would here: the filters narrow to its split, class and affordance."""
            syncing[0] = True
            try:
                split.value = image.split
                object_class.options = (ALL, *catalog.object_classes(image.split))
                object_class.value = image.object_class
                affordance.options = (ALL, *catalog.affordances(image.split, image.object_class))
                affordance.value = image.affordance
            finally:
                syncing[0] = False
            refill_lists()
            syncing[0] = True
            try:
                if image.name in image_list.options:
                    image_list.value = image.name
            finally:
                syncing[0] = False
            choose_image(image.name)
            if cloud is not None and (state.cloud is None or state.cloud.key != ("cloud", cloud.path)):
                shown = [label for label, item in clouds_shown.items() if item.path == cloud.path]
                if shown:
                    syncing[0] = True
                    try:
                        cloud_list.value = shown[0]
                    finally:
                        syncing[0] = False
                if choose_cloud(cloud):
                    session.changed("cloud")

        # Other panels (Results) open a pair through the same path as the lists.
        session.shared(PairOpener, lambda: PairOpener(open_pair))

        def refill_clouds(item: ImageItem) -> CloudItem | None:
            syncing[0] = True
            try:
                default = catalog.default_cloud(item)
                options = catalog.clouds_for(item.object_class)
                clouds_shown.clear()
                if default is not None:
                    clouds_shown[default.name + (PAIR_MARK if default.path == item.paired_cloud else "")] = default
                for cloud in options:
                    if default is None or cloud.path != default.path:
                        clouds_shown[cloud.name] = cloud
                cloud_list.options = list(clouds_shown)[: MAX_LISTED] or ["(none)"]
                if default is not None:
                    cloud_list.value = next(iter(clouds_shown))
            finally:
                syncing[0] = False
            return default

        def choose_image(name: str) -> None:
            if name == "(none)":
                return
            try:
                item = catalog.image(name)
                data = context.dataset_image(item)
            except IagError as exc:
                session.notify("Cannot open this image", str(exc), error=True)
                return
            state.set_image(data)
            changes = ["image", "boxes"]
            if not (keep_cloud.value and state.cloud is not None):
                cloud = refill_clouds(item)
                if cloud is not None and source_key(state.cloud) != ("cloud", cloud.path):  # an oriented cloud stays
                    if choose_cloud(cloud):
                        changes.append("cloud")
            session.changed(*changes)

        def choose_cloud(cloud: CloudItem) -> bool:
            try:
                state.set_cloud(context.dataset_cloud(cloud))
            except IagError as exc:
                session.notify("Cannot open this point cloud", str(exc), error=True)
                return False
            return True

        @split.on_update
        def _(event) -> None:
            if not syncing[0]:
                refill_images()

        @reload.on_click
        def _(event) -> None:
            choose_image(image_list.value)
            cloud = clouds_shown.get(cloud_list.value)
            if cloud is not None and choose_cloud(cloud):
                session.changed("cloud")

        @object_class.on_update
        def _(event) -> None:
            if not syncing[0]:
                refill_images()

        @affordance.on_update
        def _(event) -> None:
            if not syncing[0]:
                refill_images()

        @image_list.on_update
        def _(event) -> None:
            if not syncing[0] and user_event(event):
                choose_image(image_list.value)

        @cloud_list.on_update
        def _(event) -> None:
            if syncing[0] or not user_event(event):
                return
            cloud = clouds_shown.get(cloud_list.value)
            if cloud is not None and choose_cloud(cloud):
                session.changed("cloud")

        session.on_start(refill_images)

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        if not changes & {"image", "boxes", "selection", "grounding"}:
            return
        image = state.image
        if image is None:
            return
        subject, obj = state.boxes["subject"], state.boxes["object"]
        regions = weights = None
        if state.show_regions and obj is not None:
            regions = object_regions(obj, image.size)
            result = state.current_result()
            if state.selected_row is not None and result is not None:
                row = result.grounding.similarity[state.selected_row]
                spread = float(row.max() - row.min())
                weights = (row - row.min()) / spread if spread > 0 else np.zeros_like(row)
        preview.image = preview_image(
            image.image, subject, obj, max_size=360, regions=regions, region_weights=weights,
            selected_region=state.selected_column,
        )
