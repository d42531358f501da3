"""Cross-similarity: phi ``[64, 16]`` of Joint Region Alignment, and where its rows and columns are.

Row i of phi belongs to the i-th sa3 centre of the cloud (the point
``PreparedCloud.sa3_centres``), column j to the j-th cell of the 4x4
object-box regions of the image (row-major). Choosing a row marks that
centre in the cloud and shades the image regions by the row; choosing a
column (here, or by clicking a cell on the image plane) outlines that region
and colours the 64 centres by the column.
"""

from __future__ import annotations

import numpy as np
import viser

from explorer.colors import heat_colors
from explorer.figures import SimilarityFigure, region_close_up
from explorer.glossary import hint, term
from explorer.panels import user_event
from explorer.session import ClientSession

__all__ = ["build_similarity_panel"]

NONE = -1  # slider value meaning "nothing chosen"


def _unit(values: np.ndarray) -> np.ndarray:
    """``values`` scaled to [0, 1] (all zeros when constant)."""
    spread = float(values.max() - values.min())
    return (values - values.min()) / spread if spread > 0 else np.zeros_like(values)


GRID_EXPLAINED = ("phi's 16 object regions, one column each; the grid runs past the object box on the right by "
                  "half a feature cell, as the network widens the box it reads")
PHI_EXPLAINED = (f"{term('phi')} between the cloud and the object box: a row is an {term('sa3 centre')} of the cloud, "
                 f"a column one cell of the white 4x4 grid on the image ({GRID_EXPLAINED}).")


def build_similarity_panel(gui: viser.GuiApi, session: ClientSession) -> None:
    state, view = session.state, session.view
    figure = SimilarityFigure()

    with gui.add_folder("Cross-similarity phi"):
        gui.add_markdown(PHI_EXPLAINED)
        picture = gui.add_image(figure.render(None), label="rows: sa3 centres of the cloud; columns: object-box regions")
        row = gui.add_slider("Row (sa3 centre)", NONE, 63, 1, NONE,
                             hint=hint("sa3 centre") + "; -1: none; marks the centre in the cloud")
        column = gui.add_slider("Column (region)", NONE, 15, 1, NONE, hint="-1: none; outlines the region on the image")
        close_up = gui.add_image(np.full((60, 80, 3), 240, dtype=np.uint8), label="object regions (shaded by the chosen row)")
        regions = gui.add_checkbox("Show the 4x4 regions", state.show_regions,
                                   hint="the white grid on the image plane and the preview: " + GRID_EXPLAINED)
        centres = gui.add_checkbox("Show the 64 centres", True, hint="coloured by the chosen column of phi")

    def chosen(value: int) -> int | None:
        return None if int(value) == NONE else int(value)

    @row.on_update
    def _(event) -> None:
        if user_event(event):
            state.select(row=chosen(row.value), column=state.selected_column)
            session.changed("selection")

    @column.on_update
    def _(event) -> None:
        if user_event(event):
            state.select(row=state.selected_row, column=chosen(column.value))
            session.changed("selection")

    @regions.on_update
    def _(event) -> None:
        state.show_regions = bool(regions.value)
        session.changed("selection")

    @centres.on_update
    def _(event) -> None:
        session.changed("selection")

    @session.on_redraw
    def _(changes: frozenset[str]) -> None:
        if not changes & {"grounding", "selection", "cloud", "display", "image", "boxes"}:
            return
        result = state.current_result()
        phi = result.grounding.similarity if result is not None else None
        row.value = NONE if state.selected_row is None else state.selected_row
        column.value = NONE if state.selected_column is None else state.selected_column
        picture.image = figure.render(phi, state.selected_row, state.selected_column)
        image, obj = state.image, state.boxes["object"]
        if image is not None and obj is not None:
            weights = None
            if phi is not None and state.selected_row is not None:
                weights = _unit(phi[state.selected_row])
            close_up.image = region_close_up(
                image.image, obj, size=280, region_weights=weights, selected_region=state.selected_column
            )
        points = state.sa3_centres()
        if points is None or phi is None:
            view.show_centres(None, None, None)
            return
        selected = points[state.selected_row] if state.selected_row is not None else None
        if centres.value and state.selected_column is not None:
            view.show_centres(points, heat_colors(_unit(phi[:, state.selected_column]), "viridis"), selected)
        else:
            view.show_centres(None, None, selected)
