"""The explorer's terms in plain words, in one place: the hover text of every control and table that uses them.

:func:`term` marks a term in a markdown element so that the browser shows its
meaning on hover (viser's markdown renders the HTML ``<abbr>`` tag); the same
words are the ``hint`` of the controls named after a term.
"""

from __future__ import annotations

import html

__all__ = ["TERMS", "term", "hint"]

TERMS: dict[str, str] = {
    "gate": "the object gate: the network's own reading of which object class the cloud (and the photo) show; "
            "it weighs the affordances that class has",
    "phi": "phi: how strongly each part of the cloud (a row: an sa3 centre) matches each part of the object box "
           "(a column: one cell of its 4x4 grid), before the network turns it into weights",
    "sa3 centre": "sa3 centre: one of the 64 points the cloud network summarises the cloud around; each is a row of phi",
    "AUC": "AUC: how well the heatmap ranks the truly afforded points above the others (100 = perfectly, 50 = by chance)",
    "aIOU": "aIOU: the overlap of the heatmap and the ground truth, averaged over thresholds (100 = identical)",
    "SIM": "SIM: the similarity of the heatmap and the ground truth as distributions over the points (1 = identical)",
    "MAE": "MAE: the mean absolute difference of the heatmap and the ground truth per point (0 = identical)",
    "threshold": "threshold: a point at or above it counts as afforded (the mask, the share in the top line)",
    "subject": "subject box: the person or hand acting",
    "object": "object box: the thing acted on",
}


def hint(name: str) -> str:
    """The plain-words meaning of term ``name`` (a key of :data:`TERMS`)."""
    return TERMS[name]


def term(name: str, shown: str | None = None) -> str:
    """``shown`` (default: the term itself) in markdown, with the term's meaning on hover."""
    return f'<abbr title="{html.escape(TERMS[name], quote=True)}">{html.escape(shown or name)}</abbr>'
