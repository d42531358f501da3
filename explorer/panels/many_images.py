"""One cloud, many images (the paper's Fig. 8): the current cloud grounded through several images.

The images are the test images (or all images) of the cloud's class, each
with its own boxes, or images chosen by hand: the current image with its
boxes as drawn, or uploads (the whole image as the object box). The cloud's
point branch runs once. Each copy of the cloud in the scene has its image
(with the boxes) beside it and is labelled with the predicted top-1
affordance and, where the cloud has ground truth for the image's
affordance, SIM.
"""

from __future__ import annotations

import viser

from iag.errors import IagError
from iag.data.io import BoxPair

from explorer.panels import escape_markdown
from explorer.studies.choosing import shortfall_note
from explorer.studies import IMAGE_SETS, MAX_CELLS, HandPicked, ManyImages, choose_images, follow_study_table, format_seconds, study_state
from explorer.session import ClientSession
from explorer.panels.uploads import image_from_upload

__all__ = ["build_many_images_panel", "DEFAULT_COUNT"]

DEFAULT_COUNT = 12


def _table(study) -> str:
    rows = []
    for shown in study.cells:
        cell = shown.cell
        sim = "n/a" if cell.sim is None else f"{cell.sim:.3f}"
        known = shown.image.affordance or "?"
        rows.append(f"| {escape_markdown(shown.name)} | {known} | {cell.affordance} {100 * cell.probability:.0f}% | {sim} |")
    head = (f"{len(study.cells)} images in **{format_seconds(study.seconds)}** "
            f"(server; grounding {format_seconds(study.ground_seconds)})")
    return head + "\n\n| image | its affordance | top-1 | SIM |\n|---|---|---|---|\n" + "\n".join(rows)


def build_many_images_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    studies, state, context = study_state(session), session.state, session.context
    catalog = context.catalog

    with gui.add_folder("One cloud, many images", expand_by_default=False):
        gui.add_markdown("The current cloud through several images, one copy per image with the image beside it.")
        how = gui.add_dropdown("Images", IMAGE_SETS if catalog is not None else IMAGE_SETS[2:])
        count = gui.add_slider("How many", 1, MAX_CELLS, 1, DEFAULT_COUNT)
        with gui.add_folder("Chosen by hand", expand_by_default=False):
            add_current = gui.add_button("Add the current image and boxes", icon=viser.Icon.PLUS)
            upload = gui.add_upload_button(
                "Add an uploaded image", icon=viser.Icon.UPLOAD, mime_type="image/jpeg,image/png,image/webp",
                hint="the whole image is the object box",
            )
            clear = gui.add_button("Clear the list", icon=viser.Icon.TRASH)
            listed = gui.add_markdown("No image chosen yet.")
        run = gui.add_button("Ground through these images", icon=viser.Icon.LAYOUT_GRID)
        shortfall = gui.add_markdown("")
        result = gui.add_markdown("")

    picked = HandPicked(session, listed, "image", name=lambda chosen: chosen[0].name)
    picked.wire(how, count, clear)

    @add_current.on_click
    def _(event) -> None:
        with state.lock:
            image, subject, obj = state.image, state.boxes["subject"], state.boxes["object"]
        if image is None or obj is None:
            session.notify("No image", "choose or upload an image with an object box first", error=True)
            return
        picked.add((image, BoxPair(object=obj, subject=subject)))

    @upload.on_upload
    def _(event) -> None:
        image = image_from_upload(session, upload.value, "Image not added")
        if image is not None:
            picked.add((image, None))

    @run.on_click
    def _(event) -> None:
        if how.value == "chosen by hand":
            if not picked.items:
                session.notify("No images", "add images to the list first (Chosen by hand)", error=True)
                return
            shortfall.content = ""
            studies.ask(ManyImages(tuple(picked.items), "chosen by hand"))
            return
        image, cloud = state.image, state.cloud
        object_class = (cloud.object_class if cloud is not None else None) or (image.object_class if image else None)
        try:
            items = choose_images(catalog, how.value, object_class, int(count.value))
            images = tuple((context.dataset_image(item), None) for item in items)
        except IagError as exc:
            session.notify("No images", str(exc), error=True)
            return
        kind = "test images" if how.value == IMAGE_SETS[0] else "images"
        shortfall.content = shortfall_note(len(images), int(count.value), kind, f"of class {object_class}")
        if shortfall.content:
            session.notify("Fewer images than asked", shortfall.content)
        studies.ask(ManyImages(images, how.value))

    def show(study) -> None:
        result.content = _table(study)

    follow_study_table(session, "one cloud, many images", show)
