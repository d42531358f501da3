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
  cloud's cached point encoding; the top line opens with the answer (the
  top affordance and the share of the points at the threshold), the top-3
  with the photo and with it hidden (a grey picture, the same boxes) show
  whether the photo decided; colour maps (the paper's grey to red, viridis) with a colour bar, a
  threshold for the binary mask, the point size;
- ground truth beside the prediction, the error view, and the pair's AUC,
  aIOU, SIM and MAE: a dataset image's affordance comes from its file name,
  an upload's is unknown until the user names it (Photo's affordance);
- the cross-similarity phi with its rows (sa3 centres) and columns (object
  regions) shown in the cloud and on the image;
- studies: one image against many clouds, one cloud through many images,
  robustness to rotation / partialness / jitter / dropout, several models
  side by side (repeat ``--checkpoint``);
- results: a whole test split evaluated as ``iag-eval`` does (or its saved
  results loaded), charts per affordance / object, the confusion matrix,
  pairs ranked worst first and opened in the main view ("Back to my input"
  puts the user's own back), two models and corruptions compared;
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

import logging
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
import viser

import iag
from iag.constants import SETTINGS
from iag.errors import IagError, InputError
from iag.inference import Grounder

from explorer.catalog import DatasetCatalog
from explorer.loading import LoadingScreen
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
from explorer.server import open_server, server_url
from explorer.session import ClientSession
from explorer.context import ExplorerContext
from explorer.inputs import CloudData, ImageData
from explorer.uploads import MAX_UPLOAD_BYTES, safe_name
from explorer.upload_guard import UploadGuard

__all__ = ["ExplorerApp", "TABS", "open_context", "create_app", "encode_first_sample", "first_sample", "build_client_gui"]

log = logging.getLogger(__name__)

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
        server: serve on this running server (from :func:`~explorer.server.open_server`)
            instead of starting one; tabs already open get their GUI now.
        loading: the loading screen those tabs show, removed from each once its GUI is built.
    """

    def __init__(
        self,
        context: ExplorerContext,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        server: viser.ViserServer | None = None,
        loading: LoadingScreen | None = None,
    ):
        self.context = context
        self.sessions: dict[int, ClientSession] = {}
        self._lock = threading.Lock()
        self._loading = loading
        self.server = server if server is not None else open_server(host, port)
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
        return server_url(self.server)

    def session(self, client_id: int) -> ClientSession:
        with self._lock:
            return self.sessions[client_id]

    def _connect(self, client: viser.ClientHandle) -> None:
        started = time.perf_counter()
        session = ClientSession(client, self.context)
        build_client_gui(session)
        log.info("tab %d: GUI built in %.2f s", client.client_id, time.perf_counter() - started)
        if self._loading is not None:
            self._loading.remove(client.client_id)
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
    progress: Callable[[str, float], None] | None = None,
) -> ExplorerContext:
    """Load the models and index the dataset (files are read later, when picked).

    ``progress(what, fraction)``, when given, hears of each step (the loading screen shows it).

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
    say = progress or (lambda what, fraction: None)
    steps = len(checkpoints) + 2  # each model, the dataset index, the warm-up
    grounders = {}
    for done, (name, path) in enumerate(zip(_model_names(checkpoints), checkpoints)):
        say(f"reading {Path(path).name}", 0.1 + 0.85 * done / steps)
        started = time.perf_counter()
        grounders[name] = Grounder(iag.load_model(path, device=device), device=device)
        log.info("loaded %s in %.1f s", path, time.perf_counter() - started)
    if data is not None:
        say(f"indexing {data}", 0.1 + 0.85 * len(checkpoints) / steps)
    catalog = DatasetCatalog.scan(data, setting) if data is not None else None
    context = ExplorerContext(grounders, catalog)
    context.results_sources = ResultsSources.open(
        grounders, checkpoints, cache_dir, data=catalog.root if catalog is not None else None
    )  # the Results tab's files and cache
    if warm_up:
        say("warming up the network on the first sample", 0.1 + 0.85 * (steps - 1) / steps)
        image, cloud = first_sample(context)
        context.warm_up(image, cloud)
    return context


def encode_first_sample(context: ExplorerContext) -> None:
    """Read the sample every new tab starts on and encode its cloud for every model.

    What a tab's first pass needs before it can ground, and no more: when a tab
    is waiting for the models, :meth:`ExplorerContext.warm_up`'s extra
    groundings would only delay its first heatmap (its first pass is the warm-up).
    """
    image, cloud = first_sample(context)
    # A model that reads the body loads MediaPipe's models (about a second) and reads the first image beside
    # the cloud's encoding, not after it.
    reading = context.keypoints(image) if image is not None else None
    if cloud is not None:
        for name in context.model_names:
            context.prepared_cloud(cloud, name)
    if reading is not None:
        reading.result()


def first_sample(context: ExplorerContext) -> tuple[ImageData | None, CloudData | None]:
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
