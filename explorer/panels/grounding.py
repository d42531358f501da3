"""Live grounding: the heatmap on the cloud, the top-3 affordances, and how long grounding took.

:func:`build_summary_panel` is the line at the top of the sidebar: the answer
first (the top affordance and the share of the points at or above the
threshold), then, when the cloud's class is known, that class's affordances
ranked among themselves, the object gate's readings folded one click away, the
server time of the last grounding and what is being grounded.
:func:`build_grounding_panel` starts with the top-3 with the photo and with the
photo hidden (a grey picture, the same boxes: whether the photo decided) and
the Photo's affordance (``unknown`` for an upload until the user names it: it
picks the ground truth compared, never the heatmap); then the display: the model (when
several are loaded), the colour map with its colour bar, the binary mask at
a threshold, the point size, the Object class whose affordances are
ranked among themselves (the cloud file's own when it names one; the user
may name one for a mesh or change it, which never re-grounds), and, for a
model whose photo names the class too, the crop of the object box that its
ImageNet classifier reads.
"""

from __future__ import annotations

import numpy as np
import viser

from iag.affordances import a_class
from iag.constants import AFFORDANCES, OBJECT_AFFORDANCES
from iag.errors import IagError
from iag.inference import photo_crop_pixels

from explorer.changes import INPUT_CHANGES, Change
from explorer.colors import COLORMAPS, colorbar_image, heat_colors, mask_colors
from explorer.glossary import hint, term
from explorer.panels import escape_markdown, user_event
from explorer.session import ClientSession
from explorer.state import UNKNOWN_AFFORDANCE, ExplorerState, GroundingResult

__all__ = [
    "build_summary_panel", "build_grounding_panel", "prediction_colors", "object_ranking", "summary_text", "affordance_table",
    "photo_crop_view", "NOT_KNOWN", "answer_text", "gate_text", "share_above", "photo_decides_text",
    "photo_affordance_note",
]

NOT_KNOWN = "not known"  # the Object class dropdown's value for a cloud of no known class


def object_ranking(state: ExplorerState, result: GroundingResult) -> tuple[str, tuple[tuple[str, float], ...]] | None:
    """The class of the cloud ``result`` was grounded on and its affordances ranked among themselves;
    None when that cloud is not the current one or its class is not known (a mesh or plain cloud the user
    has named no class for)."""
    cloud, object_class = state.cloud, state.object_class
    if cloud is None or cloud.key != result.cloud_key or object_class is None:
        return None
    return object_class, result.grounding.top_for(object_class)


def prediction_colors(session: ClientSession) -> np.ndarray | None:
    """``[N, 3]`` uint8 colours of the current prediction under the display settings; None before one."""
    state = session.state
    result = state.current_result()
    if result is None:
        return None
    heatmap = result.grounding.heatmap
    if state.show_mask:
        return mask_colors(heatmap, state.threshold, state.colormap)
    return heat_colors(heatmap, state.colormap)


def share_above(heatmap: np.ndarray, threshold: float) -> float:
    """The fraction of the points whose heatmap value is at or above ``threshold`` (what the binary mask colours)."""
    return float(np.mean(heatmap >= threshold)) if heatmap.size else 0.0


def answer_text(state: ExplorerState, result: GroundingResult) -> str:
    """The answer in plain words: the top affordance with its probability, and the share of the points the heatmap
    puts at or above the threshold (e.g. ``**sit 64%**, on 23% of the points (at or above 0.50)``); then the next two."""
    (name, p), *others = result.grounding.top
    heatmap = result.grounding.heatmap
    share = share_above(heatmap, state.threshold)
    line = (f"**{name} {100 * p:.0f}%**, on {100 * share:.0f}% of the points "
            f"(at or above the {term('threshold')} {state.threshold:.2f})")
    if others:
        line += " · then " + ", ".join(f"{other} {100 * q:.0f}%" for other, q in others)
    return line


def gate_text(grounding) -> str:
    """The object gate's readings in one line ('' for a model without one)."""
    if grounding.photo_classes:
        name, p = grounding.object_classes[0]
        (cloud_name, cloud_p), (photo_name, photo_p) = grounding.cloud_classes[0], grounding.photo_classes[0]
        return (f"the object reads as {a_class(name)} ({100 * p:.0f}%): the cloud alone {cloud_name} "
                f"{100 * cloud_p:.0f}%, the photo alone {photo_name} {100 * photo_p:.0f}%")
    if grounding.object_classes:
        name, p = grounding.object_classes[0]
        return f"the cloud reads as {a_class(name)} ({100 * p:.0f}%)"
    return ""


def summary_text(state: ExplorerState) -> str:
    """The sidebar's top line: the answer first (:func:`answer_text`); when the cloud's class is known, that class's
    affordances ranked among themselves; the object gate's readings folded one click away; the server time; what
    is grounded. Where the gate is unsure of the class (``Grounding.object_unsure``) and none is known, it asks the
    user to name it."""
    image = state.image.name if state.image is not None else "none"
    cloud = state.cloud.name if state.cloud is not None else "none"
    inputs = f"image `{image}` · cloud `{cloud}`"  # names never hold a backtick (safe_name)
    result = state.result
    if state.problem is not None and not state.is_current:
        return f"**Not grounded:** {escape_markdown(state.context.page_text(state.problem))}  \n{inputs}"
    if result is None:
        return f"Waiting for an image and a cloud.  \n{inputs}"
    top = answer_text(state, result)
    grounding = result.grounding
    ranking = object_ranking(state, result)
    if ranking is not None:
        object_class, ranked = ranking
        among = [f"{name} {100 * p:.0f}%" for name, p in ranked]
        top += f"  \nas {a_class(object_class)}: " + " · ".join([f"**{among[0]}**", *among[1:]])
    elif grounding.object_unsure:
        top += ("  \n*unsure what the object is, so is the top-1: name it under Heatmap > Object class to rank "
                "its affordances*")
    gate = gate_text(grounding)
    if gate:
        top += f"\n\n<details><summary>why: the object {term('gate')}</summary>{gate}</details>\n\n"
    else:
        top += "  \n"
    return f"{top}grounded in **{1000 * result.seconds:.0f} ms** (server) · {inputs}"


def photo_decides_text(state: ExplorerState) -> str:
    """One line: the top-3 with the photo and with the photo hidden (a flat grey picture, the same boxes), and
    whether the photo changed the top-1; '' before both are of the current inputs."""
    result, hidden = state.current_result(), state.without_photo
    if result is None or hidden is None or not (state.is_current and state.without_photo_is_current):
        return "With the photo and without it: *grounding the photo hidden ...*" if result is not None else ""

    def top(grounding) -> str:
        return ", ".join(f"{name} {100 * p:.0f}%" for name, p in grounding.top)

    decided = result.grounding.top[0][0] != hidden.grounding.top[0][0]
    verdict = ("**the photo decided**: without it the top-1 is another" if decided
               else "the same top-1 without it: the cloud and the boxes decide")
    line = f"With the photo: {top(result.grounding)} · photo hidden (grey, same boxes): {top(hidden.grounding)} · {verdict}"
    body = body_text(state, result.grounding)
    return f"{line}  \n{body}" if body else line


def body_text(state: ExplorerState, grounding) -> str:
    """What the body in the photo said (a model with a body cue), or why it said nothing; '' for other models."""
    if state.context.grounder(state.model).model.body_head is None:
        return ""
    problem = state.context.body_problem
    if problem is not None:
        return f"*The photo is read without the body*: {problem}"
    said = grounding.body_top(k=3)
    if not said:
        return "The body: *no person or hand found in the photo*, so the photo's pixels and boxes speak alone"
    return "The body (pose and hands about the object box) says: " + ", ".join(f"{n} {100 * p:.0f}%" for n, p in said)


def affordance_table(state: ExplorerState) -> str:
    """The Heatmap folder's table: the network's top-3 and, for a cloud of known class, its affordances."""
    result = state.result
    if result is None:
        return ""
    rows = "\n".join(f"| {name} | {100 * p:.1f}% |" for name, p in result.grounding.top)
    text = f"| affordance | probability |\n|---|---|\n{rows}\n\nmodel `{result.model}`"
    grounding = result.grounding
    readings = (("the object reads as", grounding.object_classes), ("the cloud alone", grounding.cloud_classes),
                ("the photo alone", grounding.photo_classes)) if grounding.photo_classes else (
                ("the cloud reads as", grounding.object_classes),)
    for title, classes in readings:
        if classes:
            rows = "\n".join(f"| {name} | {100 * p:.1f}% |" for name, p in classes)
            text += f"\n\n| {title} | probability |\n|---|---|\n{rows}"
    ranking = object_ranking(state, result)
    if ranking is not None:
        object_class, ranked = ranking
        rows = "\n".join(f"| {name} | {100 * p:.1f}% |" for name, p in ranked)
        text += f"\n\n| as {a_class(object_class)} | among its affordances |\n|---|---|\n{rows}"
    return text


def photo_crop_view(state: ExplorerState) -> np.ndarray | None:
    """``[224, 224, 3]`` uint8 the crop of the current object box that the photo's class reading sees; None when
    the last grounding has no photo reading (a model without ``photo_object``) or there is nothing to crop."""
    result = state.current_result()
    if result is None or not result.grounding.photo_classes:
        return None
    try:
        return photo_crop_pixels(state.prepared_image())
    except IagError:
        return None


def build_summary_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    summary = gui.add_markdown("Loading ...")

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        if changes & {Change.GROUNDING, Change.IMAGE, Change.CLOUD, Change.OBJECT_CLASS, Change.DISPLAY}:
            summary.content = summary_text(session.state)


WITHOUT_PHOTO_PAUSE_S = 0.25  # the inputs must rest this long before the photo-hidden grounding runs (drags stay fast)
OBJECT_CLASS_NOTE = ("Object class: ranks this class's affordances among themselves (the top line's \"as a ...\"); "
                     "the heatmap stays as it is.")


def photo_affordance_note(state: ExplorerState) -> str:
    """What the Photo's affordance control stands for now."""
    image = state.image
    if image is None:
        return ""
    if state.photo_affordance_named:
        return f"Photo's affordance: **{image.affordance}**, from its file name."
    if state.photo_affordance is None:
        return ("Photo's affordance: *unknown*: name what the person does in your photo to compare with the cloud's "
                "ground truth of it (Ground truth, below).")
    return f"Photo's affordance: **{state.photo_affordance}**, as you named it."


def build_grounding_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    state, context, view = session.state, session.context, session.view

    with gui.add_folder("Heatmap"):
        photo_line = gui.add_markdown("")
        affordance = gui.add_dropdown(
            "Photo's affordance", (UNKNOWN_AFFORDANCE, *AFFORDANCES), initial_value=UNKNOWN_AFFORDANCE,
            hint="what the person in your photo does; it picks the ground truth compared, never the heatmap "
                 "(a dataset image's comes from its file name)",
        )
        photo_note = gui.add_markdown("")
        model = gui.add_dropdown("Model", context.model_names, initial_value=state.model, visible=len(context.model_names) > 1)
        colormap = gui.add_dropdown(
            "Colour map", COLORMAPS, initial_value=state.colormap, hint="grey-red: the paper's; viridis: perceptual"
        )
        colorbar = gui.add_image(colorbar_image(state.colormap), label="heatmap value")
        show_mask = gui.add_checkbox("Binary mask", state.show_mask, hint="colour the points at or above the threshold only")
        threshold = gui.add_slider("Threshold", 0.0, 1.0, 0.01, state.threshold, disabled=not state.show_mask,
                                   hint=hint("threshold") + "; tick Binary mask to see the cut")
        point_size = gui.add_slider("Point size", 0.005, 0.08, 0.0025, state.point_size)
        object_class = gui.add_dropdown(
            "Object class", (NOT_KNOWN, *OBJECT_AFFORDANCES), initial_value=state.object_class or NOT_KNOWN,
            hint="rank this class's affordances among themselves too (the heatmap does not change); a PIAD point "
                 "file names its own",
        )
        gui.add_markdown(OBJECT_CLASS_NOTE)
        top = gui.add_markdown("")
        crop = gui.add_image(np.full((112, 112, 3), 240, dtype=np.uint8), visible=False,
                             label="what the photo's class reading sees: the object box, in the photo's proportions")
    shown_crop: list = [None, None]  # the image and object box whose crop is shown, so that it is sent once

    @affordance.on_update
    def _(event) -> None:
        if not user_event(event) or state.photo_affordance_named:
            return
        state.set_photo_affordance(affordance.value)
        session.changed(Change.PHOTO_AFFORDANCE, Change.COMPARE)

    @model.on_update
    def _(event) -> None:
        if user_event(event):
            state.set_model(model.value)
            session.changed("model")

    @colormap.on_update
    def _(event) -> None:
        state.set_colormap(colormap.value)
        session.changed("display")

    @show_mask.on_update
    def _(event) -> None:
        state.show_mask = bool(show_mask.value)
        threshold.disabled = not state.show_mask
        session.changed("display")

    @threshold.on_update
    def _(event) -> None:
        state.threshold = float(threshold.value)
        session.changed("display")

    @point_size.on_update
    def _(event) -> None:
        state.point_size = float(point_size.value)
        session.changed("display", "compare")

    @object_class.on_update
    def _(event) -> None:
        if user_event(event):
            state.set_object_class(None if object_class.value == NOT_KNOWN else object_class.value)
            session.changed("object_class")

    @session.on_compute
    def _(changes: frozenset[str]) -> None:
        # The photo-hidden grounding waits for the inputs to rest, so that a drag re-grounds as fast as before.
        if changes & INPUT_CHANGES:
            session.later(WITHOUT_PHOTO_PAUSE_S, Change.WITHOUT_PHOTO)
        elif Change.WITHOUT_PHOTO in changes and state.is_current and not state.without_photo_is_current:
            state.ground_without_photo()

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        if changes & {Change.IMAGE, Change.PHOTO_AFFORDANCE}:
            named = state.photo_affordance_named
            affordance.disabled = named or state.image is None
            affordance.value = state.photo_affordance or UNKNOWN_AFFORDANCE
            photo_note.content = photo_affordance_note(state)
        if changes & {Change.GROUNDING, Change.WITHOUT_PHOTO}:
            photo_line.content = photo_decides_text(state)
        if "cloud" in changes:
            object_class.value = state.object_class or NOT_KNOWN
        if "display" in changes:
            colorbar.image = colorbar_image(state.colormap, threshold=state.threshold if state.show_mask else None)
        if changes & {"grounding", "cloud", "object_class"}:
            top.content = affordance_table(state)
        if changes & {"grounding", "image", "boxes"}:
            _show_photo_crop(state, crop, shown_crop)
        if not changes & {"grounding", "display", "cloud"}:
            return
        prepared = state.prepared
        colours = prediction_colors(session)
        if prepared is None:
            return
        points = prepared.normalised
        if colours is None or colours.shape[0] != points.shape[0]:
            colours = np.full((points.shape[0], 3), 190, dtype=np.uint8)
        view.show_prediction(points, colours, state.point_size)


def _show_photo_crop(state: ExplorerState, crop: viser.GuiImageHandle, shown: list) -> None:
    """Show the photo reading's crop of the current image and object box (sent only when they changed); hide
    it for a model without a photo reading or before a grounding."""
    result = state.current_result()
    if result is None or not result.grounding.photo_classes:
        crop.visible, shown[:] = False, [None, None]
        return
    image, box = state.image, state.boxes["object"]
    if not (shown[0] is image and shown[1] == box):
        pixels = photo_crop_view(state)
        if pixels is None:
            crop.visible, shown[:] = False, [None, None]
            return
        crop.image, shown[:] = pixels, [image, box]
    crop.visible = True
