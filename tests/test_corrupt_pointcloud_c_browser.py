"""The robustness view in headless Chromium: a PointCloud-C kind at its five levels, and all seven at one level."""

from __future__ import annotations

import numpy as np
import pytest

from iag.data.corrupt_pointcloud_c import LEVELS, POINTCLOUD_C
from explorer.studies import study_state
from test_explorer_browser import choose, open_explorer
from test_explorer_studies_browser import app, run_and_wait  # noqa: F401  (app is a fixture)

pytestmark = [pytest.mark.usefixtures("app_threads"), pytest.mark.browser, pytest.mark.timeout(120), pytest.mark.slow]


def test_pointcloud_c_kind_at_five_levels_and_seven_at_one(app, page):  # noqa: F811
    session = open_explorer(app, page)
    studies = study_state(session)
    page.get_by_role("tab", name="Studies").click()
    page.get_by_text("Robustness", exact=True).click()
    choose(page, "Corruption", "add_local")
    run_and_wait(page, session, studies, "This kind at levels 0-4")
    cells = [c.cell for c in studies.study.cells]
    assert [c.name for c in cells] == ["clean"] + [f"add_local {level}" for level in LEVELS]
    for level, cell in zip(LEVELS, cells[1:]):
        added = cell.point_index < 0
        assert added.sum() == 100 * (level + 1) and len(cell.points) == len(cell.heatmap)
        if cell.ground_truth is not None:
            assert (cell.ground_truth[added] == 0).all()
    assert len(studies.scene.cells) == 6

    run_and_wait(page, session, studies, "All seven PointCloud-C at this level")
    names = [c.cell.name for c in studies.study.cells]
    assert names == ["clean"] + [f"{kind} 2" for kind in POINTCLOUD_C]  # the default severity
    sizes = {c.cell.name: len(c.cell.points) for c in studies.study.cells}
    n = sizes["clean"]
    assert sizes["dropout_global 2"] == int(n * 0.5) and sizes["add_global 2"] == n + 30
    assert sizes["dropout_local 2"] == n - 300 and sizes["scale 2"] == n
    np.testing.assert_array_equal(studies.study.cells[3].cell.point_index, np.arange(n))  # rotate keeps every point
