"""The ``iag-explore`` command: serve the page at once, load the models behind it.

Importing torch, torchvision and the network takes seconds, so the command
checks what it can without them (options, that the paths exist), starts
viser and prints the URL first; then it imports the network code, loads the
checkpoints and indexes the dataset while the page already shows a
:class:`~explorer.loading.LoadingScreen`. The full GUI (:mod:`explorer.app`)
replaces it in every open tab when ready. A loading error ends the command
with the same message and status as a bad path does, and is shown in the
open tabs first.

This module imports nothing heavy at the top: torch arrives in
:func:`load_app`.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import viser

from iag.constants import SETTINGS
from iag.errors import CheckpointError, DatasetError, IagError, InputError

from explorer.loading import LoadingScreen
from explorer.server import (
    DEFAULT_CHECKPOINT,
    DEFAULT_DATA,
    default_threads,
    is_loopback,
    open_server,
    server_url,
)
from explorer.memory import HeapTrimmer, limit_malloc_arenas, release_gpu_library_pages

if TYPE_CHECKING:
    from explorer.app import ExplorerApp

__all__ = ["main", "serve", "build_parser", "load_app", "check_paths"]

log = logging.getLogger(__name__)

ERROR_SHOWN_S = 1.0  # how long open tabs get to receive a loading error before the server stops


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


def check_paths(data: Path | None, checkpoints: Sequence[Path]) -> None:
    """The mistakes found without torch, so that they fail before anything is served.

    The messages are those ``iag.load_model`` and the dataset catalog give for
    the same paths (tests compare them); what needs reading the files is
    checked while loading.
    """
    for path in checkpoints:
        if not Path(path).is_file():
            raise CheckpointError(path, "no such checkpoint file")
    if data is not None and not Path(data).is_dir():
        raise DatasetError(data, "no such folder, expected a PIAD root (holding Seen/ and Unseen/) or a setting folder")


def load_app(
    server: viser.ViserServer,
    loading: LoadingScreen,
    data: Path | None,
    setting: str,
    checkpoints: Sequence[Path],
    device: str = "cpu",
    threads: int | None = None,
    cache_dir: Path | None = None,
) -> ExplorerApp:
    """Import the network code, open the models and dataset, and put the app's GUI on ``server``.

    Tabs already open get their GUI in place of ``loading``'s screen; this
    returns once the app is serving.

    Raises:
        InputError / CheckpointError / DatasetError: as :func:`explorer.app.open_context`.
    """
    started, cpu_started = time.perf_counter(), time.process_time()
    loading.step("importing torch and the network code", 0.02)
    import torch

    from explorer.app import ExplorerApp, encode_first_sample, open_context

    log.info("imported the network code in %.1f s (%.1f s of CPU)", time.perf_counter() - started, time.process_time() - cpu_started)
    torch.set_num_threads(threads or default_threads())
    context = open_context(data, setting, checkpoints, device, warm_up=False, progress=loading.step, cache_dir=cache_dir)
    if device == "cpu":
        release_gpu_library_pages()  # torch's CUDA build touched them at import; this process never runs them
    loading.step("encoding the first cloud", 0.9)
    encode_first_sample(context)
    loading.step("building the page", 0.98)
    loading.finish()
    return ExplorerApp(context, server=server, loading=loading)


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
    data, checkpoints = _default_paths(data, checkpoint)
    if not is_loopback(host):
        print(
            f"iag-explore: warning: listening on {host}, not on loopback: anyone who can reach this machine "
            "can use the explorer and upload files to it (use --host 127.0.0.1 to keep it local)",
            file=sys.stderr,
        )
    check_paths(data, checkpoints)
    server = open_server(host, port)
    app: ExplorerApp | None = None
    trimmer = HeapTrimmer()
    try:
        if port and server.get_port() != port:
            print(f"iag-explore: port {port} is taken, serving on {server.get_port()} instead", file=sys.stderr)
        print(f"iag-explore: open {server_url(server)}", flush=True)
        loading = LoadingScreen(server, f"loading model {', '.join(path.stem for path in checkpoints)}")
        try:
            app = load_app(server, loading, data, setting, checkpoints, device, threads, cache_dir)
        except Exception as exc:  # an IagError is the user's to fix; anything else is a bug, shown as well
            loading.fail(str(exc) if isinstance(exc, IagError) else f"{type(exc).__name__}: {exc}")
            if loading.tabs:
                time.sleep(ERROR_SHOWN_S)
            raise
        import torch  # loaded by now

        print(
            f"iag-explore: ready: {app.context.catalog.root if app.context.catalog else 'no dataset'} ({setting}), "
            f"model {', '.join(app.context.model_names)} on {device} ({torch.get_num_threads()} CPU threads)",
            flush=True,
        )
        while True:
            time.sleep(3600.0)
    except KeyboardInterrupt:
        pass
    finally:
        trimmer.stop()
        if app is not None:
            app.stop()  # the tabs' sessions, then the server
        else:
            server.stop()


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
    limit_malloc_arenas()  # before viser and torch start their threads
    try:
        serve(args.data, args.setting, args.checkpoint, args.host, args.port, args.device, args.threads, args.cache_dir)
    except IagError as exc:
        print(f"iag-explore: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
