"""One image, many clouds (the paper's Fig. 7): the current image and boxes grounded on a set of clouds.

The set is the clouds of the image's class (its test pair first), clouds of
the other classes (the classes taking turns), or clouds chosen by hand from
the dataset index (and the current cloud, e.g. an upload). Every cloud is
encoded once per model and kept; the image branch runs once for the batch.
Each copy in the scene is coloured by its own prediction and labelled with
its class, the predicted top-1 affordance and, where the cloud has ground
truth for the image's affordance, SIM.
"""

from __future__ import annotations

import viser

from iag.errors import IagError

from explorer.catalog import ALL, CloudItem
from explorer.panels import escape_markdown
from explorer.studies.choosing import shortfall_note
from explorer.studies import CLOUD_SETS, MAX_CELLS, HandPicked, ManyClouds, choose_clouds, follow_study_table, format_seconds, study_state
from explorer.session import ClientSession

__all__ = ["build_many_clouds_panel", "DEFAULT_COUNT"]

DEFAULT_COUNT = 12
_MAX_LISTED = 400


def _table(study) -> str:
    rows = []
    for shown in study.cells:
        cell = shown.cell
        sim = "n/a" if cell.sim is None else f"{cell.sim:.3f}"
        top = f"{cell.affordance} {100 * cell.probability:.0f}%"
        rows.append(f"| {escape_markdown(shown.name)} | {cell.object_class or '?'} | {top} | {sim} |")
    head = (f"{len(study.cells)} clouds in **{format_seconds(study.seconds)}** "
            f"(server; grounding {format_seconds(study.ground_seconds)})")
    return head + "\n\n| cloud | class | top-1 | SIM |\n|---|---|---|---|\n" + "\n".join(rows)


def build_many_clouds_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    studies, state, context = study_state(session), session.state, session.context
    catalog = context.catalog

    with gui.add_folder("One image, many clouds"):
        gui.add_markdown("The current image and boxes on a set of clouds, each coloured by its own prediction.")
        how = gui.add_dropdown("Clouds", CLOUD_SETS if catalog is not None else CLOUD_SETS[2:], hint="which clouds to ground on")
        count = gui.add_slider("How many", 1, MAX_CELLS, 1, DEFAULT_COUNT, hint="for the same or other classes")
        with gui.add_folder("Chosen by hand", expand_by_default=False):
            if catalog is not None:
                classes = tuple(name for name in dict.fromkeys(c.object_class for c in catalog.clouds))
                cloud_class = gui.add_dropdown("Class", (ALL, *classes))
                cloud_list = gui.add_dropdown("Cloud", ("(none)",))
                add = gui.add_button("Add this cloud", icon=viser.Icon.PLUS)
            add_current = gui.add_button("Add the current cloud", icon=viser.Icon.PLUS, hint="e.g. an uploaded cloud")
            clear = gui.add_button("Clear the list", icon=viser.Icon.TRASH)
            listed = gui.add_markdown("No cloud chosen yet.")
        run = gui.add_button("Ground on these clouds", icon=viser.Icon.LAYOUT_GRID)
        shortfall = gui.add_markdown("")
        result = gui.add_markdown("")

    picked = HandPicked(session, listed, "cloud", name=lambda c: c.name,
                        key=lambda c: c.path if isinstance(c, CloudItem) else c.key)
    picked.wire(how, count, clear)
    add_to_list = picked.add

    if catalog is not None:
        shown_clouds: dict[str, CloudItem] = {}

        def refill() -> None:
            shown_clouds.clear()
            for item in catalog.clouds_for(cloud_class.value)[:_MAX_LISTED]:
                shown_clouds.setdefault(item.name, item)
            cloud_list.options = list(shown_clouds) or ["(none)"]

        refill()

        @cloud_class.on_update
        def _(event) -> None:
            refill()

        @add.on_click
        def _(event) -> None:
            item = shown_clouds.get(cloud_list.value)
            if item is not None:
                add_to_list(item)

    @add_current.on_click
    def _(event) -> None:
        cloud = state.cloud
        if cloud is None:
            session.notify("No cloud", "choose or upload a cloud first (Input tab)", error=True)
            return
        if cloud.source == "dataset" and catalog is not None:
            try:
                add_to_list(catalog.cloud(cloud.key[1]))
                return
            except IagError:
                pass
        add_to_list(cloud)

    @run.on_click
    def _(event) -> None:
        if how.value == "chosen by hand":
            if not picked.items:
                session.notify("No clouds", "add clouds to the list first (Chosen by hand)", error=True)
                return
            shortfall.content = ""
            studies.ask(ManyClouds(tuple(picked.items), "chosen by hand"))
            return
        image, cloud = state.image, state.cloud
        object_class = (image.object_class if image is not None else None) or (cloud.object_class if cloud else None)
        first = None
        if cloud is not None and cloud.source == "dataset":
            try:
                first = catalog.cloud(cloud.key[1])
            except IagError:
                first = None
        try:
            clouds = choose_clouds(catalog, how.value, object_class, int(count.value), first=first)
        except IagError as exc:
            session.notify("No clouds", str(exc), error=True)
            return
        shortfall.content = shortfall_note(
            len(clouds), int(count.value), "clouds", f"of class {object_class}" if how.value == "same class" else "of other classes"
        )
        if shortfall.content:
            session.notify("Fewer clouds than asked", shortfall.content)
        studies.ask(ManyClouds(tuple(clouds), how.value))

    def show(study) -> None:
        result.content = _table(study)

    follow_study_table(session, "one image, many clouds", show)
