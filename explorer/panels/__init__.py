"""The explorer's panels, one module each.

Every panel is a function ``build_<name>_panel(gui, session)``: it adds its
controls to ``gui`` (a client's GUI, or a tab or folder of it) top to bottom,
wires each control's callback as a closure over the session's state, and
registers a redraw with :meth:`explorer.session.ClientSession.on_redraw`.
"""

from __future__ import annotations

__all__ = ["escape_markdown", "user_event"]

_MARKDOWN_SPECIALS = "\\`*_{}[]()<>#+!|~"


def escape_markdown(text: str) -> str:
    """``text`` shown literally in a viser markdown element (file names from uploads included)."""
    return "".join("\\" + ch if ch in _MARKDOWN_SPECIALS else ch for ch in str(text))


def user_event(event) -> bool:
    """True for a change a user made in the browser, False for one the server made (no client)."""
    return getattr(event, "client", None) is not None
