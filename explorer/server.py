"""The explorer's server, without torch: the viser server as the explorer sets it up, its address, the defaults.

Both the command (:mod:`explorer.launch`, which starts before torch is
imported) and the app (:mod:`explorer.app`) use these, so they live here and
neither of those imports the other for them.
"""

from __future__ import annotations

import contextlib
import io
import ipaddress
import os
from pathlib import Path

import viser

from explorer import viser_icons

__all__ = ["open_server", "server_url", "is_loopback", "default_threads",
           "ASSETS", "DEFAULT_DATA", "DEFAULT_CHECKPOINT"]

ASSETS = Path(__file__).resolve().parents[1] / "assets"
DEFAULT_DATA = ASSETS / "synthpiad"
DEFAULT_CHECKPOINT = ASSETS / "demo_model.pt"


def open_server(host: str = "127.0.0.1", port: int = 8080) -> viser.ViserServer:
    """Start viser, themed and with the explorer's camera; ``port`` moves on when taken (see ``get_port()``)."""
    viser_icons.install()
    with contextlib.redirect_stdout(io.StringIO()):  # viser's own banner; the command prints the URL itself
        server = viser.ViserServer(host=host, port=port, label="iag-explore", verbose=False)
    server.gui.configure_theme(control_width="large", show_share_button=False, brand_color=(200, 40, 30))
    server.gui.main_panel.dock_right()  # the scene keeps the rest of the window to itself
    server.scene.set_up_direction("+y")
    # The image, the prediction and the comparison side by side, facing the camera.
    server.initial_camera.up = (0.0, 1.0, 0.0)
    server.initial_camera.position = (0.0, 0.3, 5.6)
    server.initial_camera.look_at = (0.0, 0.0, 0.0)
    return server


def server_url(server: viser.ViserServer) -> str:
    """The address to open in a browser (loopback for a server listening on every address)."""
    host = server.get_host()
    shown = "127.0.0.1" if host in ("", "0.0.0.0") else ("[::1]" if host == "::" else host)
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    return f"http://{shown}:{server.get_port()}"


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def default_threads() -> int:
    """CPU threads for the network: half the cores. Groundings are small and one at a time; on
    a busy machine more threads than free cores make torch's threads wait on each other (on
    the 2-core development machine, 2 threads under load took 10x longer than 1)."""
    return max(1, (os.cpu_count() or 2) // 2)
