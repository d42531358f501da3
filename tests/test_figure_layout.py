"""Paper-style figures laid out by iag.render.layout, checked on the drawn figure.

Every check reads matplotlib's own text extents (``get_window_extent`` with
the canvas renderer after a draw): no two texts intersect, no text covers a
panel or the colour bar, none leaves the figure, and each title is shown in
full. They run on ``iag-render``'s grids and on the explorer's exports (the
main view and study grids, through the Export tab's own functions) at the
smallest and largest panel sizes the tab offers, with long names, and on the
bundled default's export at every offered size; the PDF and SVG files are
parsed.
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import re
import types
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from matplotlib.text import Text
from PIL import Image

from explorer.app import first_sample, open_context
from explorer.server import DEFAULT_CHECKPOINT, DEFAULT_DATA
from explorer.panels.compare import compare_values
from explorer.panels.export import (
    PANEL_SIZES,
    RESOLUTIONS,
    FigureOptions,
    browser_figure,
    export_figure,
    main_view,
)
from explorer.context import ExplorerContext
from explorer.state import ExplorerState
from explorer.studies import ManyClouds, ManyImages, choose_clouds, run_study
from iag import render
from iag.errors import InputError
from iag.render.layout import GridText, TextMeasure, layout_grid, split_detail, wrap_text
from iag.render.output import figure_bytes
from iag.inference import Grounder

pytestmark = pytest.mark.usefixtures("app_threads")

SMALLEST, LARGEST = PANEL_SIZES[0], PANEL_SIZES[-1]
LONG_MODEL = "IAG_Seen_finetuned_on_SynthPIAD_seed_1234_best"
LONG_NAMES = (
    "StorageFurniture · Point_Train_StorageFurniture_1234_rescanned",
    "Earphone · Point_Test_Earphone_with_a_very_long_name_77",
    "upload_of_a_kitchen_mug_scanned_with_a_phone_2026-12-15.ply",
    "Knife · Point_Train_Knife_3",
    "Display · Point_Test_Display_5",
)
LONG_CAPTION = "pourable 93% · SIM 0.87 · AUC 0.91 · aIOU 0.33"
needs_assets = pytest.mark.skipif(
    not (DEFAULT_DATA.is_dir() and DEFAULT_CHECKPOINT.is_file()), reason="the bundled SynthPIAD or demo model is missing"
)


# ------------------------------------------------------------------ the check, from matplotlib's own extents


def drawn_texts(figure) -> list[tuple[str, object]]:
    """``(text, extent in display pixels)`` of every visible, non-empty text of the drawn figure."""
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    return [(t.get_text(), t.get_window_extent(renderer)) for t in figure.findobj(Text)
            if t.get_visible() and t.get_text().strip()]


def _intersect(a, b) -> bool:
    return min(a.x1, b.x1) > max(a.x0, b.x0) and min(a.y1, b.y1) > max(a.y0, b.y0)


def layout_problems(figure) -> list[str]:
    """What overlaps or sticks out, as sentences (none for a clean figure)."""
    texts = drawn_texts(figure)
    renderer = figure.canvas.get_renderer()
    axes = [(f"axes {i}", ax.get_window_extent(renderer)) for i, ax in enumerate(figure.axes)]
    width, height = figure.canvas.get_width_height()
    problems = []
    for text, box in texts:
        if box.x0 < 0 or box.y0 < 0 or box.x1 > width or box.y1 > height:
            problems.append(f"{text!r} {box.bounds} leaves the {width}x{height} figure")
    for (a, box_a), (b, box_b) in itertools.combinations(texts, 2):
        if _intersect(box_a, box_b):
            problems.append(f"{a!r} {box_a.bounds} intersects {b!r} {box_b.bounds}")
    for (text, box), (name, panel) in itertools.product(texts, axes):
        if _intersect(box, panel):
            problems.append(f"{text!r} {box.bounds} covers {name} {panel.bounds}")
    return problems


def assert_clear(figure) -> str:
    """Fails with every problem found; returns all the drawn text, spaces and line breaks removed."""
    problems = layout_problems(figure)
    assert not problems, "\n".join(problems)
    return "".join(re.sub(r"\s+", "", text) for text, _ in drawn_texts(figure))


def squeezed(text: str) -> str:
    return re.sub(r"\s+", "", text)


def test_the_check_sees_overlaps_and_text_outside():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(2, 1), dpi=100)
    FigureCanvasAgg(figure)
    figure.text(0.5, 0.5, "prediction (demo_model)", ha="center", fontsize=12)
    figure.text(0.55, 0.5, "ground truth", ha="center", fontsize=12)
    problems = layout_problems(figure)
    assert any("intersects" in p for p in problems) and any("leaves" in p for p in problems)


# ------------------------------------------------------------------ the engine's rules


@pytest.mark.parametrize("text", [
    "Img_Test_StorageFurniture_pull_12", "partial 0.5", "x" * 90, "ground truth: wrapgrasp (Point_Test_Vase_1)",
    "StorageFurniture · Point_Train_StorageFurniture_1234_rescanned",
])
@pytest.mark.parametrize("width", [30.0, 80.0, 160.0])
def test_wrapped_lines_fit_and_keep_every_character(text, width):
    measure = TextMeasure(100)
    lines = wrap_text(text, width, 10.0, measure, bold=True)
    assert "".join(lines).replace(" ", "") == text.replace(" ", "")
    for line in lines:
        assert line == line.strip() and line
        assert len(line) == 1 or measure.width(line, 10.0, True) <= width, line
    if measure.width(text, 10.0, True) <= width:
        assert lines == [text]


def test_wrapping_breaks_at_words_and_keeps_numbers_whole():
    measure = TextMeasure(100)
    width = measure.width("partial", 10.0) + 1
    assert wrap_text("partial 0.5", width, 10.0, measure) == ["partial", "0.5"]
    width = measure.width("Point_Test_", 10.0) + 1
    assert wrap_text("Vase · Point_Test_Vase_1", width, 10.0, measure) == ["Vase ·", "Point_Test_", "Vase_1"]
    assert wrap_text("  ", 50, 10.0, measure) == []


def grid_text(headers, row_labels=(None,), columns=3):
    return GridText(len(row_labels), columns, headers, list(row_labels), [[None] * columns for _ in row_labels])


def test_a_shared_detail_moves_to_an_empty_row_label():
    assert split_detail("prediction (demo_model)") == ("prediction", "demo_model")
    assert split_detail("Vase · wrapgrasp") == ("Vase · wrapgrasp", None)
    titles = ["Vase · wrapgrasp", f"prediction ({LONG_MODEL})", "ground truth: wrapgrasp"]
    layout = layout_grid(grid_text({0: titles}), panel_size=120)
    assert layout.row_labels == (LONG_MODEL,)
    assert {t.text.replace("\n", " ") for t in layout.texts if t.role == "title"} >= {"prediction"}
    # Not when the row has a label, when the details differ, or when the title fits on one line.
    assert layout_grid(grid_text({0: titles}, ("GT",)), panel_size=120).row_labels == ("GT",)
    differing = ["a (one_long_model_name)", "b (another_long_model_name)", "c"]
    assert layout_grid(grid_text({0: differing}), panel_size=120).row_labels == (None,)
    assert layout_grid(grid_text({0: ["p (m)", "q", "r"]}), panel_size=240).row_labels == (None,)


def test_the_figure_grows_with_its_text():
    short = layout_grid(grid_text({0: ["a", "b", "c"]}), panel_size=120)
    long = layout_grid(grid_text({0: list(LONG_NAMES[:3])}), panel_size=120)
    assert long.height > short.height and long.panels[0][0][1] > short.panels[0][0][1]
    labelled = layout_grid(grid_text({0: ["a", "b", "c"]}, ("a row label long enough to wrap twice or more",)),
                           panel_size=120)
    assert labelled.panels[0][0][0] > short.panels[0][0][0]  # the left margin holds the wrapped label
    with pytest.raises(InputError, match="row_labels"):
        layout_grid(GridText(2, 1, {}, [None], [[None], [None]]), panel_size=120)


# ------------------------------------------------------------------ iag-render's grids


def solid(colour, size=8):
    return np.full((size, size, 3), colour, dtype=np.uint8)


@pytest.mark.parametrize("panel_size", [SMALLEST, LARGEST])
@pytest.mark.parametrize("dpi", [100, 300])
def test_render_columns_with_long_names_is_clear(panel_size, dpi):
    panels = [[solid((40 * j, 90, 30)), render.ImagePanel(solid((200, 20 * j, 20), 16), title=LONG_CAPTION)]
              for j in range(5)]
    row_titles = ["Image", LONG_MODEL]
    figure = render.render_columns(panels, row_titles=row_titles, column_titles=list(LONG_NAMES), cols=3,
                                   panel_size=panel_size, dpi=dpi)
    shown = assert_clear(figure)
    for name in (*LONG_NAMES, LONG_MODEL, LONG_CAPTION):
        assert squeezed(name) in shown, name
    # The panels keep their exact size, the text found room around them.
    renderer = figure.canvas.get_renderer()
    sizes = {tuple(np.round(ax.get_window_extent(renderer).size).astype(int)) for ax in figure.axes[:-1]}
    assert sizes == {(panel_size, panel_size)}


def test_names_are_drawn_as_given_never_as_maths():
    # An upload's name is text: "$...$" is not typeset, a line break in it is a space.
    name = "scan_$x^2$_v1\n.ply"
    figure = render.render_grid([[render.ImagePanel(solid((9, 9, 9)), title=name)]], column_titles=[f"{name} (m)"],
                                panel_size=SMALLEST)
    texts = [text for text, _ in drawn_texts(figure)]
    assert any("$x^2$" in t for t in texts) and all("\n.ply" not in t for t in texts)
    assert_clear(figure)


# ------------------------------------------------------------------ the explorer's exports


@pytest.fixture(scope="module")
def bundled():
    if not (DEFAULT_DATA.is_dir() and DEFAULT_CHECKPOINT.is_file()):
        pytest.skip("the bundled SynthPIAD or demo model is missing")
    return open_context(DEFAULT_DATA, "Seen", [DEFAULT_CHECKPOINT], warm_up=False)


def state_on(context: ExplorerContext) -> ExplorerState:
    """A tab's state as the app opens it: the first test image and its cloud, grounded."""
    image, cloud = first_sample(context)
    state = ExplorerState(context)
    state.set_image(image)
    state.set_cloud(cloud)
    state.ground()
    return state


def exported_main_view(state: ExplorerState):
    # The main view with the comparison cloud as the Compare panel shows it (the ground truth, by default).
    return main_view(state, compare_values(types.SimpleNamespace(state=state)))


@pytest.fixture(scope="module")
def default_view(bundled):
    return exported_main_view(state_on(bundled))


def long_named(study, names=LONG_NAMES):
    """``study`` with long titles and captions, and clouds thinned to 256 points (the text is what is tested)."""
    cells = []
    for i, cell in enumerate(study.cells):
        keep = np.linspace(0, len(cell.points) - 1, 256).astype(int)
        cells.append(dataclasses.replace(cell, title=names[i % len(names)], caption=LONG_CAPTION,
                                         points=cell.points[keep], values=cell.values[keep]))
    lead = study.lead and dataclasses.replace(study.lead, name="Img_Test_StorageFurniture_pull_with_a_long_name_12",
                                              object_class=None)
    return dataclasses.replace(study, cells=tuple(cells), lead=lead)


@pytest.mark.parametrize("panel_size", [SMALLEST, LARGEST])
def test_main_view_export_with_long_names_is_clear(bundled, panel_size):
    grounder = next(iter(bundled.grounders.values()))
    context = ExplorerContext({LONG_MODEL: Grounder(grounder.model)}, bundled.catalog)
    study = exported_main_view(state_on(context))
    assert study.cells[0].title == f"prediction ({LONG_MODEL})"
    study = dataclasses.replace(study, lead=dataclasses.replace(study.lead, name="Img_Test_Vase_wrapgrasp_with_a_long_name_1",
                                                                object_class=None))
    content, figure = export_figure(study, FigureOptions(panel_size=panel_size, dpi=150))
    shown = assert_clear(figure)
    for text in ("Img_Test_Vase_wrapgrasp_with_a_long_name_1", "prediction", LONG_MODEL, study.cells[0].caption,
                 study.cells[1].title):
        assert squeezed(text) in shown, text
    assert Image.open(io.BytesIO(content)).size == figure.canvas.get_width_height()


@pytest.mark.parametrize("panel_size", [SMALLEST, LARGEST])
@pytest.mark.parametrize("kind", ["clouds", "images"])
def test_study_grid_export_with_long_names_is_clear(bundled, panel_size, kind):
    state = state_on(bundled)
    if kind == "clouds":
        clouds = choose_clouds(bundled.catalog, "other classes", state.cloud.object_class, 5)
        study = run_study(ManyClouds(tuple(clouds)), bundled, state)
        options = FigureOptions(panel_size=panel_size, truth_row=True, image_beside=panel_size == SMALLEST)
    else:
        study = run_study(ManyImages(((state.image, None),) * 3), bundled, state)
        options = FigureOptions(panel_size=panel_size, columns=2)
    study = long_named(study)
    _, figure = export_figure(study, options)
    shown = assert_clear(figure)
    for name in LONG_NAMES[: len(study.cells)]:
        assert squeezed(name) in shown, name
    assert squeezed(LONG_CAPTION) in shown


def test_an_export_too_large_is_refused_before_drawing(bundled):
    state = state_on(bundled)
    clouds = choose_clouds(bundled.catalog, "other classes", state.cloud.object_class, 5)
    study = run_study(ManyClouds(tuple(clouds)), bundled, state)
    many = dataclasses.replace(study, cells=study.cells * 4)  # 20 copies, 6 to a band
    options = FigureOptions(panel_size=LARGEST, dpi=300, truth_row=True, image_beside=True)
    with pytest.raises(InputError, match=r"figure: \d+ x 6 panels of 1440 px would exceed 64 megapixels"):
        export_figure(many, options)


@needs_assets
@pytest.mark.parametrize("panel_size", PANEL_SIZES)
def test_bundled_default_export_is_clear_at_every_panel_size(default_view, panel_size):
    """The Export figure of a new tab on the bundled default, nothing changed, at each slider value."""
    for dpi in sorted(RESOLUTIONS.values()) if panel_size in (SMALLEST, LARGEST) else [150]:
        content, figure = export_figure(default_view, FigureOptions(panel_size=panel_size, dpi=dpi))
        shown = assert_clear(figure)
        for text in ("Vase · wrapgrasp", "prediction", "demo_model", "ground truth: wrapgrasp", "heatmap"):
            assert squeezed(text) in shown, text
        png = Image.open(io.BytesIO(content))
        assert png.format == "PNG" and png.size == figure.canvas.get_width_height()
        assert round(png.info["dpi"][0]) == dpi
        # A panel has panel_size screen pixels (100 dpi) times dpi / 100.
        renderer = figure.canvas.get_renderer()
        assert round(figure.axes[0].get_window_extent(renderer).width) == round(panel_size * dpi / 100)


@needs_assets
def test_pdf_and_svg_exports_parse(default_view):
    options = FigureOptions(panel_size=SMALLEST)
    _, figure = export_figure(default_view, options)
    width_pt, height_pt = figure.get_size_inches() * 72

    svg, _ = export_figure(default_view, dataclasses.replace(options, fmt="svg"))
    root = ET.fromstring(svg)
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert float(root.get("width").removesuffix("pt")) == pytest.approx(width_pt, abs=0.01)
    assert float(root.get("height").removesuffix("pt")) == pytest.approx(height_pt, abs=0.01)
    images = root.findall(".//{http://www.w3.org/2000/svg}image")
    assert len(images) >= 3  # the interaction image and the two clouds

    pdf, _ = export_figure(default_view, dataclasses.replace(options, fmt="pdf"))
    assert pdf.startswith(b"%PDF-") and pdf.rstrip().endswith(b"%%EOF")
    assert b"startxref" in pdf[-64:] and b"/Root" in pdf
    assert len(re.findall(rb"/Type\s*/Page\b(?!s)", pdf)) == 1
    box = [float(v) for v in re.search(rb"/MediaBox\s*\[\s*([\d.\s]+)\]", pdf).group(1).split()]
    assert box[:2] == [0.0, 0.0] and box[2] == pytest.approx(width_pt, abs=0.01) and box[3] == pytest.approx(height_pt, abs=0.01)
    assert b"/FontFile2" in pdf and b"/Type3" not in pdf  # TrueType fonts embedded, as publishers ask
    assert len(re.findall(rb"/Subtype\s*/Image", pdf)) >= 3

    with pytest.raises(InputError, match="format"):
        figure_bytes(figure, "jpg")
    with pytest.raises(InputError, match="resolution"):
        export_figure(default_view, dataclasses.replace(options, dpi=72))


def test_browser_view_wraps_a_long_title():
    render_pixels = np.full((200, 520, 4), 255, dtype=np.uint8)
    render_pixels[60:100, 230:290] = (255, 0, 0, 255)
    title = " on ".join(LONG_NAMES) + f" · model {LONG_MODEL}"
    figure = browser_figure(render_pixels, title)
    assert squeezed(title) in assert_clear(figure)
