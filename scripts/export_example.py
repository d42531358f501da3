"""The README's exported figure: what a new ``iag-explore`` tab's Export tab downloads on the bundled default.

    python scripts/export_example.py --out docs/export_main_view.png [--panel-size 160] [--dpi 150]

The tab is driven without a browser: the first test image and its cloud, as
the app opens them, grounded by the demo model, with the ground truth beside
the prediction; then the Export tab's own :func:`explorer.panels.export.export_figure`.
The format follows ``--out``'s suffix (``.png``, ``.pdf`` or ``.svg``).
"""

from __future__ import annotations

import argparse
import sys
import types
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from explorer.app import first_sample, open_context
from explorer.server import DEFAULT_CHECKPOINT, DEFAULT_DATA  # noqa: E402
from explorer.panels.compare import compare_values  # noqa: E402
from explorer.panels.export import (  # noqa: E402
    PANEL_SIZES,
    RESOLUTIONS,
    FigureOptions,
    export_figure,
    figure_note,
    main_view,
)
from explorer.state import ExplorerState  # noqa: E402
from iag.atomic import atomic_path  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="the figure: .png, .pdf or .svg")
    parser.add_argument("--panel-size", type=int, default=160, choices=PANEL_SIZES, help="screen pixels (default: 160)")
    parser.add_argument("--dpi", type=int, default=150, choices=sorted(RESOLUTIONS.values()), help="default: 150")
    args = parser.parse_args()
    fmt = args.out.suffix.lower().lstrip(".")
    context = open_context(DEFAULT_DATA, "Seen", [DEFAULT_CHECKPOINT], warm_up=False)
    image, cloud = first_sample(context)
    state = ExplorerState(context)
    state.set_image(image)
    state.set_cloud(cloud)
    state.ground()
    study = main_view(state, compare_values(types.SimpleNamespace(state=state)))
    content, figure = export_figure(study, FigureOptions(panel_size=args.panel_size, dpi=args.dpi, fmt=fmt))
    with atomic_path(args.out) as tmp:
        tmp.write_bytes(content)
    print(f"wrote {args.out}: {figure_note(figure, fmt)}, {len(content) / 1024:.0f} KB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
