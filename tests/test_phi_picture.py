"""The phi picture of the explorer's phi tab (explorer.figures.SimilarityFigure): each cell in the paper's colours
of phi scaled to its own range, the chosen row and column outlined, and no matplotlib on the way."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from explorer.figures import SELECTED_COLOR, SimilarityFigure
from iag.render.colours import colour_map

from conftest import REPO


def cell_centre(figure: SimilarityFigure, i: int, j: int) -> tuple[int, int]:
    (x0, y0), (w, h) = figure.ORIGIN, figure.CELL
    return y0 + i * h + h // 2, x0 + j * w + w // 2


def test_every_cell_has_its_value_s_colour():
    phi = np.random.default_rng(0).normal(size=(64, 16))
    figure = SimilarityFigure()
    picture = figure.render(phi)
    assert picture.shape == (figure.SIZE[1], figure.SIZE[0], 3) and picture.dtype == np.uint8
    unit = (phi - phi.min()) / (phi.max() - phi.min())
    expected = colour_map(unit.reshape(-1)).reshape(64, 16, 3)
    shown = np.array([[picture[cell_centre(figure, i, j)] for j in range(16)] for i in range(64)])
    np.testing.assert_array_equal(shown, expected)
    assert (shown[phi == phi.max()] == (255, 0, 0)).all()  # the largest value is the map's red


def test_the_chosen_row_and_column_are_outlined_and_nothing_else_changes():
    phi = np.random.default_rng(1).random((64, 16))
    figure = SimilarityFigure()
    plain, marked = figure.render(phi), figure.render(phi, row=17, column=9)
    (x0, y0), (w, h) = figure.ORIGIN, figure.CELL
    changed = np.argwhere((plain != marked).any(axis=2))
    on_row = (changed[:, 0] >= y0 + 17 * h - 1) & (changed[:, 0] <= y0 + 18 * h)
    on_column = (changed[:, 1] >= x0 + 9 * w - 1) & (changed[:, 1] <= x0 + 10 * w)
    assert len(changed) > 0 and (on_row | on_column).all()
    assert (marked[y0 + 17 * h - 1, x0 + 2] == SELECTED_COLOR).all()
    assert (marked[y0 + 30 * h, x0 + 9 * w - 1] == SELECTED_COLOR).all()


def test_no_grounding_shows_an_even_matrix():
    figure = SimilarityFigure()
    picture = figure.render(None)
    cells = np.array([[picture[cell_centre(figure, i, j)] for j in range(16)] for i in range(64)])
    assert (cells == colour_map(np.zeros(1))[0]).all()


def test_the_explorer_draws_phi_without_matplotlib():
    code = ("import sys, numpy as np, explorer.app; from explorer.figures import SimilarityFigure; "
            "SimilarityFigure().render(np.ones((64, 16)), 3, 4); print('matplotlib' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
