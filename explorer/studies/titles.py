"""Labels of a study: times, and titles shortened to fit above a copy.
"""

from __future__ import annotations

from collections.abc import Sequence


from explorer.inputs import ImageData


# Characters of a label above a copy that stay clear of its neighbours (wider cells with a thumbnail).
TITLE_CHARS, TITLE_CHARS_WIDE = 24, 34


def format_seconds(seconds: float) -> str:
    return f"{1000 * seconds:.0f} ms" if seconds < 1.0 else f"{seconds:.2f} s"


def short_title(title: str, limit: int) -> str:
    """``title`` in at most ``limit`` characters: the part before " · " (a class), else cut in the middle."""
    title = str(title)
    if len(title) <= limit:
        return title
    head = title.split(" · ")[0]
    if " · " in title and len(head) <= limit:
        return head
    keep = max(1, limit - 1)
    return head[: (keep + 1) // 2] + "…" + head[len(head) - keep // 2 :] if keep > 1 else head[:limit]


def fit_titles(titles: Sequence[str], limit: int) -> list[str]:
    """Titles of one grid, each in at most ``limit`` characters, alike: when one is too long,
    every ``"Class · name"`` title is cut to its class (the others through :func:`short_title`)."""
    titles = [str(t) for t in titles]
    if all(len(t) <= limit for t in titles):
        return titles
    return [short_title(t.split(" · ")[0] if " · " in t else t, limit) for t in titles]


def lead_title(lead: ImageData, limit: int) -> str:
    """An image's name in at most ``limit`` characters; a long dataset name becomes ``Class · affordance``."""
    if len(lead.name) > limit and lead.object_class and lead.affordance:
        return short_title(f"{lead.object_class} · {lead.affordance}", limit)
    return short_title(lead.name, limit)
