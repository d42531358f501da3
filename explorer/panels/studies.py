"""The Studies tab: what the scene shows, the grid's columns, following the inputs, the way back.

The studies themselves live in :mod:`explorer.studies`.
"""

from __future__ import annotations


import viser


from explorer.session import INPUT_CHANGES, ClientSession
from explorer.studies.controller import study_state
from explorer.studies.widgets import study_status

__all__ = ["build_studies_panel"]


def build_studies_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    """What the scene shows, the grid's columns, following the inputs, and the way back to the main view."""
    studies = study_state(session)
    status = gui.add_markdown(study_status(studies))
    back = gui.add_button("Back to the main view", icon=viser.Icon.ARROW_BACK_UP, disabled=True)
    with gui.add_folder("Grid", expand_by_default=False):
        columns = gui.add_slider("Columns", 0, 8, 1, 0, hint="copies per row; 0: automatic")
        follow = gui.add_checkbox("Follow the inputs", True, hint="re-run the study when the image, boxes, cloud or model change")

    @back.on_click
    def _(event) -> None:
        studies.close()

    @columns.on_update
    def _(event) -> None:
        studies.set_columns(int(columns.value))

    @follow.on_update
    def _(event) -> None:
        studies.follow = bool(follow.value)

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        if not changes & ({"study", "layout"} | INPUT_CHANGES):
            return
        status.content = study_status(studies)
        back.disabled = studies.study is None
