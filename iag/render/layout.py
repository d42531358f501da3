"""Where the text of a grid figure goes: column titles, row labels, captions and the colour bar.

One layout engine for every paper-style figure (``iag-render`` and the
explorer's Export tab both draw through :func:`iag.render.render_grid`,
which asks this module where everything goes). Text is measured with
matplotlib's own renderer at the figure's dpi, so the layout is what the
saved file shows, and the figure grows to hold its text instead of clipping
it. The rules, in order:

1. A column title is wrapped onto as many lines as it needs, each no wider
   than its panel. Lines break at spaces; a word wider than a line breaks
   after ``_``, ``/`` and ``·``, after ``-``, ``.``, ``:`` or ``,`` when a
   letter follows (so ``0.5`` stays whole) and before ``(``; a piece that is
   still too wide is cut between characters. The lines are balanced (no lone
   last character). The header band above a row is as tall as its tallest
   title.
2. A title ``"head (detail)"`` too wide for one line gives its detail to
   the row label when that row has none and every title of the header that
   has a detail has the same one (``"prediction (demo_model)"`` becomes the
   column title ``"prediction"`` over a row labelled ``"demo_model"``, as
   ``iag-render`` labels a model's row).
3. Row labels are written upwards left of their row, wrapped to the panel's
   height; the left margin is as wide as the widest.
4. Captions under panels wrap like titles; the band under a row is as tall
   as its tallest caption.
5. The colour bar (at most 1.6 panels tall, centred on the rows) has its
   tick labels and its label measured, and the right margin holds them.

No two texts then share a pixel, and none reaches outside the figure, at any
panel size (the tests check this from the drawn figure's text extents).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from iag.errors import InputError

__all__ = [
    "TextBox",
    "GridText",
    "GridLayout",
    "TextMeasure",
    "wrap_text",
    "split_detail",
    "layout_grid",
    "new_figure",
    "panel_axes",
    "draw_texts",
    "draw_colorbar",
]

_PAD = 0.35  # space between a text and what it labels, in font heights
_TICK_POINTS = 3.5 + 3.5  # matplotlib's default tick length + tick label pad, in points
_LABEL_PAD_POINTS = 4.0  # the colour bar label's default pad, in points
_TICKS = ("0.0", "0.2", "0.4", "0.6", "0.8", "1.0")

# Break opportunities: after spaces, "_", "/" and "·"; after "-", ".", ":", "," before a letter; before "(".
_BREAK = re.compile(r"(?<=[\s_/\u00b7])(?=\S)|(?<=[-.:,;])(?=[^\s\d])|(?<=[^\s(])(?=\()")
_DETAIL = re.compile(r"^(?P<head>.*\S)\s*\((?P<detail>[^()]+)\)$")


class TextMeasure:
    """Sizes of text in pixels as matplotlib draws it at ``dpi`` (a scratch Agg figure)."""

    def __init__(self, dpi: float):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.dpi = float(dpi)
        self._figure = Figure(figsize=(1, 1), dpi=dpi)
        self._renderer = FigureCanvasAgg(self._figure).get_renderer()
        self._cache: dict[tuple, tuple[float, float]] = {}

    def size(self, text: str, points: float, bold: bool = False) -> tuple[float, float]:
        """``(width, height)`` in pixels of ``text`` (lines split at ``\\n``), unrotated."""
        key = (text, round(points, 3), bold)
        if key not in self._cache:
            artist = self._figure.text(0, 0, text, fontsize=points, fontweight="bold" if bold else "normal",
                                       parse_math=False, multialignment="center")
            extent = artist.get_window_extent(self._renderer)
            artist.remove()
            self._cache[key] = (float(extent.width), float(extent.height))
        return self._cache[key]

    def width(self, text: str, points: float, bold: bool = False) -> float:
        """Width in pixels of one line of ``text`` (the renderer's own metrics, as a Text's extent has)."""
        key = (text, round(points, 3), bold, "width")
        if key not in self._cache:
            from matplotlib.font_manager import FontProperties

            properties = FontProperties(size=points, weight="bold" if bold else "normal")
            self._cache[key] = (float(self._renderer.get_text_width_height_descent(text, properties, ismath=False)[0]), 0.0)
        return self._cache[key][0]


def wrap_text(text: str, width: float, points: float, measure: TextMeasure, bold: bool = False) -> list[str]:
    """``text`` as lines no wider than ``width`` pixels (rule 1 of the module docstring).

    Words (split at spaces) stay whole where they fit a line; only a word
    wider than a line breaks at its ``_``, ``/``, ``-``, ``.`` or ``(``, and
    a piece wider than a line between characters. Of the wrappings with the
    fewest lines, the one with the narrowest longest line is taken, so a
    title does not end in a lone ``9``. Every character of ``text`` is kept,
    except spaces where a line breaks; an empty text gives no lines.
    """
    text = " ".join(str(text).split())
    if not text:
        return []
    if measure.width(text, points, bold) <= width:
        return [text]
    words: list[str] = []
    for word in re.split(r"(?<= )", text):
        if words and not any(ch.isalnum() for ch in word):
            words[-1] += word  # a lone separator ("·", "-", "|") ends its line, never starts one
        else:
            words.append(word)
    pieces = []
    for word in words:
        pieces += [word] if measure.width(word.rstrip(), points, bold) <= width else _BREAK.split(word)
    lines, cuts = _greedy(pieces, width, points, measure, bold)
    # Balance: the narrowest width that keeps as many lines and as few cuts inside pieces.
    low, high = 0.0, float(width)
    for _ in range(10):
        middle = (low + high) / 2
        trial, trial_cuts = _greedy(pieces, middle, points, measure, bold)
        if len(trial) == len(lines) and trial_cuts <= cuts:
            high = middle
        else:
            low = middle
    return _greedy(pieces, high, points, measure, bold)[0]


def _greedy(pieces: list[str], width: float, points: float, measure: TextMeasure, bold: bool) -> tuple[list[str], int]:
    """Pieces packed into lines of at most ``width`` pixels, first fit; and how many cuts inside a piece it took."""

    def fits(part: str) -> bool:
        return measure.width(part.rstrip(), points, bold) <= width

    lines: list[str] = []
    line, cuts = "", 0
    for piece in pieces:
        if fits(line + piece):
            line += piece
            continue
        if line:
            lines.append(line.rstrip())
        line = piece
        # A piece wider than a line on its own: cut it between characters (at least one a line).
        while not fits(line) and len(line.rstrip()) > 1:
            low, high = 1, len(line.rstrip()) - 1  # the longest head that fits, found by bisection
            while low < high:
                middle = (low + high + 1) // 2
                low, high = (middle, high) if fits(line[:middle]) else (low, middle - 1)
            lines.append(line[:low].rstrip())
            line = line[low:].lstrip()
            cuts += 1
    if line.strip():
        lines.append(line.rstrip())
    return lines, cuts


def split_detail(title: str) -> tuple[str, str | None]:
    """``"head (detail)"`` -> ``("head", "detail")``; a title without a final parenthesis -> ``(title, None)``."""
    match = _DETAIL.match(str(title).strip())
    if match is None:
        return str(title), None
    return match["head"], match["detail"].strip()


@dataclass(frozen=True)
class TextBox:
    """One text of the figure: ``x, y`` in pixels from the top left, where its anchor is."""

    text: str  # lines joined by "\n"
    x: float
    y: float
    points: float  # font size
    bold: bool = False
    rotation: float = 0.0
    va: str = "center"  # vertical anchor: "center", "top" or "bottom"
    role: str = "title"  # "title", "row label" or "caption"


@dataclass(frozen=True)
class GridText:
    """The text of a grid figure of ``rows x columns`` panels, as :func:`layout_grid` takes it.

    ``headers[r]`` are the column titles written above row ``r`` (one per
    column, "" for none); ``row_labels[r]`` the label of row ``r`` (None or
    "" for none); ``captions[r][c]`` the text under panel ``(r, c)``;
    ``colorbar_label`` None leaves the colour bar out.
    """

    rows: int
    columns: int
    headers: Mapping[int, Sequence[str]]
    row_labels: Sequence[str | None]
    captions: Sequence[Sequence[str | None]]
    colorbar_label: str | None = "affordance"


@dataclass(frozen=True)
class GridLayout:
    """Everything's place in pixels from the top left of a ``width x height`` figure."""

    width: int
    height: int
    dpi: int
    panel_size: int
    panels: tuple[tuple[tuple[int, int], ...], ...]  # panels[r][c] = (x, y) of its top-left corner
    texts: tuple[TextBox, ...]
    colorbar: tuple[int, int, int, int] | None  # x, y, width, height
    colorbar_label: str  # wrapped
    colorbar_points: float  # the label's font size; the ticks are 0.88 of it
    row_labels: tuple[str | None, ...]  # after rule 2, unwrapped


def layout_grid(text: GridText, *, panel_size: int, gap: int = 6, dpi: int = 100,
                font_size: float | None = None, measure: TextMeasure | None = None) -> GridLayout:
    """Place a grid's panels and text so that nothing overlaps or leaves the figure.

    Args:
        text: the grid's shape and text.
        panel_size: each panel's side in pixels.
        gap: pixels between panels.
        dpi: pixels per inch; font sizes are in points, so text is measured at it.
        font_size: the column titles' size in points (row labels alike,
            captions 0.85 of it, colour bar 0.85 and 0.75); None: a size that
            scales with the panel, about a twelfth of its side a character.
        measure: a :class:`TextMeasure` at ``dpi`` to reuse.

    See the module docstring for the rules.
    """
    rows, columns, size = int(text.rows), int(text.columns), int(panel_size)
    if rows < 1 or columns < 1:
        raise InputError(f"grid: expected at least one row and one column, got {rows} x {columns}")
    if len(text.captions) != rows or any(len(row) != columns for row in text.captions):
        raise InputError(f"captions: expected {rows} rows of {columns}")
    if len(text.row_labels) != rows:
        raise InputError(f"row_labels: {len(text.row_labels)} labels for {rows} rows")
    measure = measure or TextMeasure(dpi)
    px_per_point = dpi / 72.0
    font = float(font_size) if font_size else max(6.0, size / 18.0 / px_per_point * 1.4)
    caption_font, bar_font = font * 0.85, font * 0.85
    pad = max(2.0, _PAD * font * px_per_point)

    headers = {int(r): [str(t or "") for t in titles] for r, titles in text.headers.items()}
    for r, titles in headers.items():
        if not 0 <= r < rows or len(titles) != columns:
            raise InputError(f"headers: row {r} with {len(titles)} titles, expected rows 0..{rows - 1} of {columns}")
    row_labels = [str(t) if t else None for t in text.row_labels]
    # Rule 2: a shared detail of over-long titles moves to the empty row labels, alike in every band.
    with_detail = {r for r, titles in headers.items() if any(split_detail(t)[1] for t in titles)}
    details = {split_detail(t)[1] for r in with_detail for t in headers[r]} - {None}
    too_wide = any(split_detail(t)[1] and measure.width(t, font, True) > size for r in with_detail for t in headers[r])
    if len(details) == 1 and too_wide and not any(row_labels[r] for r in with_detail):
        detail = details.pop()
        for r in with_detail:
            row_labels[r] = detail
            headers[r] = [split_detail(t)[0] for t in headers[r]]

    def block(lines: list[str], points: float, bold: bool) -> float:
        return measure.size("\n".join(lines), points, bold)[1] if lines else 0.0

    wrapped_headers = {r: [wrap_text(t, size, font, measure, bold=True) for t in titles] for r, titles in headers.items()}
    wrapped_captions = [[wrap_text(c or "", size, caption_font, measure) for c in row] for row in text.captions]
    wrapped_labels = [wrap_text(t, size, font, measure, bold=True) if t else [] for t in row_labels]
    header_h = {r: max(block(lines, font, True) for lines in titles) for r, titles in wrapped_headers.items()}
    caption_h = [max(block(lines, caption_font, False) for lines in row) for row in wrapped_captions]
    label_w = max(block(lines, font, True) for lines in wrapped_labels)

    left = int(round(label_w + 2 * pad)) if label_w else gap
    top = int(round(pad))
    grid_w = columns * size + (columns - 1) * gap
    texts: list[TextBox] = []
    panels = []
    y = float(top)
    row_y = []
    for r in range(rows):
        if header_h.get(r):
            y += header_h[r] + pad
        row_top = int(round(y))
        row_y.append(row_top)
        xs = [left + c * (size + gap) for c in range(columns)]
        panels.append(tuple((x, row_top) for x in xs))
        for c, x in enumerate(xs):
            if r in wrapped_headers and wrapped_headers[r][c]:
                texts.append(TextBox("\n".join(wrapped_headers[r][c]), x + size / 2, row_top - pad / 2,
                                     font, True, va="bottom", role="title"))
            if wrapped_captions[r][c]:
                texts.append(TextBox("\n".join(wrapped_captions[r][c]), x + size / 2, row_top + size + pad / 2,
                                     caption_font, va="top", role="caption"))
        if wrapped_labels[r]:
            texts.append(TextBox("\n".join(wrapped_labels[r]), left / 2, row_top + size / 2, font, True,
                                 rotation=90.0, role="row label"))
        y = row_top + size + (caption_h[r] + pad if caption_h[r] else 0.0) + gap
    height = int(round(y - gap + max(gap, pad)))

    colorbar = None
    bar_label: list[str] = []
    right = gap
    if text.colorbar_label is not None:
        first, last = row_y[0], row_y[-1] + size
        bar_h = int(round(min(max((last - first) - size * 0.2, size * 0.5), size * 1.6)))  # at most 1.6 panels
        bar_w = int(round(max(10, size * 0.06)))
        bar_x = left + grid_w + 2 * gap + int(round(pad))
        bar_y = int(round(first + ((last - first) - bar_h) / 2))
        colorbar = (bar_x, bar_y, bar_w, bar_h)
        tick_w = max(measure.width(t, bar_font * 0.88) for t in _TICKS)
        bar_label = wrap_text(text.colorbar_label, bar_h, bar_font, measure)
        label_w = block(bar_label, bar_font, False)
        reach = bar_w + (_TICK_POINTS + _LABEL_PAD_POINTS) * px_per_point + tick_w + label_w
        right = int(round(bar_x - (left + grid_w) + reach + 2 * pad))
        # The ends' tick labels stand half a line above and below the bar.
        tick_h = measure.size("1.0", bar_font * 0.88)[1]
        height = max(height, int(round(bar_y + bar_h + tick_h / 2 + pad)))
    width = left + grid_w + right
    return GridLayout(width, height, int(dpi), size, tuple(panels), tuple(texts), colorbar, "\n".join(bar_label),
                      bar_font, tuple(row_labels))


def new_figure(layout: GridLayout, facecolor=(1.0, 1.0, 1.0)):
    """An empty matplotlib Figure of the layout's pixel size on an Agg canvas (no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(layout.width / layout.dpi, layout.height / layout.dpi), dpi=layout.dpi, facecolor=facecolor)
    FigureCanvasAgg(figure)
    return figure


def _fraction_box(layout: GridLayout, x: float, y: float, w: float, h: float) -> tuple[float, float, float, float]:
    return (x / layout.width, 1 - (y + h) / layout.height, w / layout.width, h / layout.height)


def panel_axes(figure, layout: GridLayout, row: int, column: int):
    """Axes (no frame) covering panel ``(row, column)`` exactly, in pixel coordinates from its top left."""
    x, y = layout.panels[row][column]
    axes = figure.add_axes(_fraction_box(layout, x, y, layout.panel_size, layout.panel_size))
    axes.set_axis_off()
    axes.set_xlim(0, layout.panel_size)
    axes.set_ylim(layout.panel_size, 0)
    return axes


def draw_texts(figure, layout: GridLayout, colour="black") -> None:
    """Write the layout's titles, row labels and captions on ``figure``."""
    for box in layout.texts:
        figure.text(box.x / layout.width, 1 - box.y / layout.height, box.text, fontsize=box.points,
                    fontweight="bold" if box.bold else "normal", rotation=box.rotation, ha="center", va=box.va,
                    multialignment="center", color=colour, parse_math=False)


def draw_colorbar(figure, layout: GridLayout, cmap) -> None:
    """The shared colour bar from 0 to 1 in ``cmap`` (a matplotlib colormap), where the layout put it."""
    if layout.colorbar is None:
        return
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    cax = figure.add_axes(_fraction_box(layout, *layout.colorbar))
    bar = figure.colorbar(ScalarMappable(norm=Normalize(0.0, 1.0), cmap=cmap), cax=cax)
    bar.set_ticks([float(t) for t in _TICKS], labels=list(_TICKS))
    bar.set_label(layout.colorbar_label, fontsize=layout.colorbar_points, labelpad=_LABEL_PAD_POINTS, parse_math=False)
    bar.ax.tick_params(labelsize=layout.colorbar_points * 0.88)
    bar.outline.set_linewidth(0.6)
