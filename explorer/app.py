"""iag-explore: inspect IAG live in the browser.

A researcher looks at a point cloud, picks or uploads an interaction image,
draws the subject and object boxes, and watches the affordance heatmap appear
on the points, without writing code. Features:

- dataset browser: filter by split, object class and affordance; pick an
  image (its own boxes come with it) and a cloud; a preview with both boxes;
- uploads of an image (JPEG, PNG, WebP) and of a cloud (any format
  ``iag-infer`` reads), capped in bytes, pixels and points;
- the cloud's up axis (y or z) and a turn with the mouse, re-grounded at once;
- boxes drawn with the mouse on the image plane in the 3D view, or typed;
- live grounding on every change of image, box, cloud or model, on the
  cloud's cached point encoding, with the top-3 affordances and the time it
  took; colour maps (the paper's grey to red, viridis) with a colour bar, a
  threshold for the binary mask, the point size;
- ground truth beside the prediction, the error view, and the pair's AUC,
  aIOU, SIM and MAE;
- the cross-similarity phi with its rows (sa3 centres) and columns (object
  regions) shown in the cloud and on the image;
- studies: one image against many clouds, one cloud through many images,
  robustness to rotation / partialness / jitter / dropout, several models
  side by side (repeat ``--checkpoint``);
- results: a whole test split evaluated as ``iag-eval`` does (or its saved
  results loaded), charts per affordance / object, the confusion matrix,
  pairs ranked worst first and opened in the main view, two models and
  corruptions compared;
- export: a paper-style PNG, PDF or SVG at 150 or 300 dpi (or the browser's
  view), ``.ply`` with colours and ``.npz`` heatmaps of what is shown, sent
  as downloads;
- every browser tab has its own state, GUI and scene.

``iag-explore`` with no arguments opens the bundled SynthPIAD and its model
from ``assets/``::

    iag-explore [--data DIR] [--setting Seen|Unseen] [--checkpoint CKPT]
                [--host 127.0.0.1] [--port 8080] [--device cpu|cuda] [--threads N] [--cache-dir DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import ipaddress
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
import viser

import iag
from iag.constants import SETTINGS
from iag.errors import CheckpointError, DatasetError, IagError, InputError
from iag.inference import Grounder

from explorer.catalog import DatasetCatalog
from explorer.panels.boxes import build_boxes_panel
from explorer.panels.compare import build_compare_panel
from explorer.panels.dataset import build_dataset_panel
from explorer.panels.export import build_export_panel
from explorer.panels.grounding import build_grounding_panel, build_summary_panel
from explorer.panels.many_clouds import build_many_clouds_panel
from explorer.panels.many_images import build_many_images_panel
from explorer.panels.models import build_models_panel
from explorer.panels.orientation import build_orientation_panel
from explorer.panels.results import ResultsSources, build_results_panel
from explorer.panels.robustness import build_robustness_panel
from explorer.panels.share import build_share_panel
from explorer.panels.similarity import build_similarity_panel
from explorer.panels.studies import build_studies_panel
from explorer.panels.uploads import build_uploads_panel
from explorer.session import ClientSession
from explorer.state import MAX_UPLOAD_BYTES, CloudData, ExplorerContext, ImageData, safe_name
from explorer.upload_guard import UploadGuard

__all__ = ["ExplorerApp", "TABS", "open_context", "create_app", "serve", "main", "DEFAULT_DATA", "DEFAULT_CHECKPOINT"]

log = logging.getLogger(__name__)

ASSETS = Path(__file__).resolve().parents[1] / "assets"
DEFAULT_DATA = ASSETS / "synthpiad"
DEFAULT_CHECKPOINT = ASSETS / "demo_model.pt"

PanelBuilder = Callable[[viser.GuiApi, ClientSession], None]
# The sidebar's tabs, in reading order: (label, icon, panels). New panels add a tab here.
TABS: tuple[tuple[str, viser.IconName, tuple[PanelBuilder, ...]], ...] = (
    ("Input", viser.Icon.PHOTO, (build_dataset_panel, build_uploads_panel, build_orientation_panel)),
    ("Boxes", viser.Icon.PENCIL, (build_boxes_panel,)),
    ("Heatmap", viser.Icon.FLAME, (build_grounding_panel, build_compare_panel)),
    ("phi", viser.Icon.GRID_DOTS, (build_similarity_panel,)),
    (
        "Studies",
        viser.Icon.LAYOUT_GRID,
        (build_studies_panel, build_many_clouds_panel, build_many_images_panel, build_robustness_panel, build_models_panel),
    ),
    ("Results", viser.Icon.CHART_BAR, (build_results_panel,)),
    ("Export", viser.Icon.DOWNLOAD, (build_export_panel, build_share_panel)),
)


class ExplorerApp:
    """The viser server with one :class:`ClientSession` per connected tab.

    Args:
        context: models and dataset, shared by every client.
        host / port: where to listen; viser moves to the next free port when
            ``port`` is taken (``port=0`` lets the system choose), see :attr:`port`.
    """

    def __init__(self, context: ExplorerContext, *, host: str = "127.0.0.1", port: int = 8080):
        self.context = context
        self.sessions: dict[int, ClientSession] = {}
        self._lock = threading.Lock()
        with contextlib.redirect_stdout(io.StringIO()):  # viser's own banner; the command prints the URL itself
            self.server = viser.ViserServer(host=host, port=port, label="iag-explore", verbose=False)
        self.server.gui.configure_theme(control_width="large", show_share_button=False, brand_color=(200, 40, 30))
        self.server.gui.main_panel.dock_right()  # the scene keeps the rest of the window to itself
        self.server.scene.set_up_direction("+y")
        # The image, the prediction and the comparison side by side, facing the camera.
        self.server.initial_camera.up = (0.0, 1.0, 0.0)
        self.server.initial_camera.position = (0.0, 0.3, 5.6)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        # Oversized uploads are refused as they start, before viser buffers them.
        self.upload_guard = UploadGuard(self.server, MAX_UPLOAD_BYTES, self._upload_refused)

    @property
    def port(self) -> int:
        """The port really served on."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("", "0.0.0.0") else ("[::1]" if host == "::" else host)
        if ":" in shown and not shown.startswith("["):
            shown = f"[{shown}]"
        return f"http://{shown}:{self.port}"

    def session(self, client_id: int) -> ClientSession:
        with self._lock:
            return self.sessions[client_id]

    def _connect(self, client: viser.ClientHandle) -> None:
        session = ClientSession(client, self.context)
        build_client_gui(session)
        with self._lock:
            self.sessions[client.client_id] = session
        session.start()

    def _upload_refused(self, client_id: int, filename: str, why: str) -> None:
        with self._lock:
            session = self.sessions.get(client_id)
        if session is not None:
            session.notify("Upload refused", f"{safe_name(filename)}: {why}", error=True)

    def _disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
        if session is not None:
            session.close()

    def stop(self) -> None:
        with self._lock:
            sessions = list(self.sessions.values())
            self.sessions.clear()
        for session in sessions:
            session.close()
        self.server.stop()


def build_client_gui(session: ClientSession) -> None:
    """One tab's sidebar: the summary line, then the tabs of :data:`TABS`."""
    gui = session.client.gui
    build_summary_panel(gui, session)
    tabs = gui.add_tab_group()
    for label, icon, builders in TABS:
        with tabs.add_tab(label, icon):
            for build in builders:
                build(gui, session)


# ----------------------------------------------------------------- opening


def _model_names(paths: Sequence[Path]) -> list[str]:
    names: list[str] = []
    for path in paths:
        name = Path(path).stem
        while name in names:
            name = f"{name}#{len(names) + 1}"
        names.append(name)
    return names


def open_context(
    data: Path | None,
    setting: str = "Seen",
    checkpoints: Sequence[Path] = (),
    device: str = "cpu",
    *,
    warm_up: bool = True,
    cache_dir: Path | None = None,
) -> ExplorerContext:
    """Load the models and index the dataset (files are read later, when picked).

    Raises:
        InputError: a bad setting or device.
        CheckpointError / DatasetError: a checkpoint or dataset that cannot be used.
    """
    if setting not in SETTINGS:
        raise InputError(f"--setting: {setting!r}, expected one of {', '.join(SETTINGS)}")
    if device not in ("cpu", "cuda"):
        raise InputError(f"--device: {device!r}, expected cpu or cuda")
    if device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: no CUDA device is available here (use --device cpu)")
    if not checkpoints:
        raise InputError("--checkpoint: expected at least one model checkpoint")
    grounders = {}
    for name, path in zip(_model_names(checkpoints), checkpoints):
        started = time.perf_counter()
        grounders[name] = Grounder(iag.load_model(path, device=device), device=device)
        log.info("loaded %s in %.1f s", path, time.perf_counter() - started)
    catalog = DatasetCatalog.scan(data, setting) if data is not None else None
    context = ExplorerContext(grounders, catalog)
    context.results_sources = ResultsSources.open(
        grounders, checkpoints, cache_dir, data=catalog.root if catalog is not None else None
    )  # the Results tab's files and cache
    if warm_up:
        image, cloud = _first_sample(context)
        context.warm_up(image, cloud)
    return context


def _first_sample(context: ExplorerContext) -> tuple[ImageData | None, CloudData | None]:
    """The sample every new tab starts on, read now, so that warming up also encodes its cloud."""
    catalog = context.catalog
    if catalog is None:
        return None, None
    first = (catalog.filter_images("Test") or list(catalog.images))[0]
    try:
        cloud = catalog.default_cloud(first)
        return context.dataset_image(first), (context.dataset_cloud(cloud) if cloud is not None else None)
    except IagError as exc:  # the tab says so when it opens this sample
        log.warning("could not preload %s: %s", first.name, exc)
        return None, None


def create_app(
    data: Path | None,
    setting: str = "Seen",
    checkpoints: Sequence[Path] = (),
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    device: str = "cpu",
    warm_up: bool = True,
    cache_dir: Path | None = None,
) -> ExplorerApp:
    """Open the models and dataset, then start serving (in background threads)."""
    context = open_context(data, setting, checkpoints, device, warm_up=warm_up, cache_dir=cache_dir)
    return ExplorerApp(context, host=host, port=port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _default_paths(data: Path | None, checkpoints: Sequence[Path] | None) -> tuple[Path, list[Path]]:
    """The bundled SynthPIAD and demo model where no path is given; clear errors when they are missing."""
    if data is None:
        data = DEFAULT_DATA
        if not data.is_dir():
            raise DatasetError(
                data,
                "the bundled SynthPIAD dataset is missing; generate it with "
                f"`iag-synth --out {data} --scale small`, or open another dataset with --data DIR",
            )
    if not checkpoints:
        path = DEFAULT_CHECKPOINT
        if not path.is_file():
            raise CheckpointError(
                path,
                "the bundled demo model is missing; train it on SynthPIAD as the README describes "
                "(iag-train), or give a model with --checkpoint CKPT (e.g. the published IAG_Seen.pt)",
            )
        checkpoints = [path]
    return Path(data), [Path(p) for p in checkpoints]


def default_threads() -> int:
    """CPU threads for the network: half the cores. Groundings are small and one at a time; on
    a busy machine more threads than free cores make torch's threads wait on each other (on
    the 2-core development machine, 2 threads under load took 10x longer than 1)."""
    return max(1, (os.cpu_count() or 2) // 2)


def serve(
    data: Path | None = None,
    setting: str = "Seen",
    checkpoint: Sequence[Path] | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    device: str = "cpu",
    threads: int | None = None,
    cache_dir: Path | None = None,
) -> None:
    """Serve the explorer until interrupted; the parameters are the command line's options."""
    if threads is not None and threads < 1:
        raise InputError(f"--threads: {threads}, expected a positive number of CPU threads")
    torch.set_num_threads(threads or default_threads())
    data, checkpoints = _default_paths(data, checkpoint)
    if not is_loopback(host):
        print(
            f"iag-explore: warning: listening on {host}, not on loopback: anyone who can reach this machine "
            "can use the explorer and upload files to it (use --host 127.0.0.1 to keep it local)",
            file=sys.stderr,
        )
    app = create_app(data, setting, checkpoints, host=host, port=port, device=device, cache_dir=cache_dir)
    if port and app.port != port:
        print(f"iag-explore: port {port} is taken, serving on {app.port} instead", file=sys.stderr)
    print(
        f"iag-explore: {app.context.catalog.root if app.context.catalog else 'no dataset'} ({setting}), "
        f"model {', '.join(app.context.model_names)} on {device} ({torch.get_num_threads()} CPU threads)"
    )
    print(f"iag-explore: open {app.url}", flush=True)
    try:
        while True:
            time.sleep(3600.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iag-explore",
        description=(
            "Inspect IAG in the browser: pick or upload an image and a point cloud, "
            "draw the boxes, see the affordance heatmap."
        ),
    )
    parser.add_argument("--data", type=Path, default=None, help=f"PIAD-format dataset root (default: the bundled {DEFAULT_DATA})")
    parser.add_argument("--setting", choices=SETTINGS, default="Seen", help="partition to browse (default: Seen)")
    parser.add_argument(
        "--checkpoint",
        type=Path,
        action="append",
        default=None,
        help=f"IAG checkpoint, published or ours; repeat to switch between models (default: {DEFAULT_CHECKPOINT})",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1, this machine only)")
    parser.add_argument("--port", type=int, default=8080, help="port (default: 8080; the next free one when taken)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where the network runs (default: cpu)")
    parser.add_argument("--threads", type=int, default=None, help="CPU threads for the network (default: half the cores)")
    parser.add_argument(
        "--cache-dir", type=Path, default=None,
        help="where the Results tab keeps evaluated splits (default: $XDG_CACHE_HOME/iag-explore or ~/.cache/iag-explore)",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log what is loaded and how long it takes")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The ``iag-explore`` command: parse ``argv`` (default: the process's) and :func:`serve`."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.verbose:
        for name in ("explorer", "iag"):
            logging.getLogger(name).setLevel(logging.INFO)
    if not 0 <= args.port <= 65535:
        print(f"iag-explore: error: --port {args.port}: expected 0..65535", file=sys.stderr)
        return 2
    try:
        serve(args.data, args.setting, args.checkpoint, args.host, args.port, args.device, args.threads, args.cache_dir)
    except IagError as exc:
        print(f"iag-explore: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
