"""Studies in the explorer: what a study panel asks for, how it is computed, and how it is shown.

The paper's analyses, on the tab's current inputs:

- one image, many clouds (Fig. 7): the current image and boxes grounded on a
  set of clouds (same class, other classes, or chosen by hand);
- one cloud, many images (Fig. 8): the current cloud through several images;
- robustness (supplement C.8): the current pair with the cloud corrupted
  (rotate, partial, jitter, dropout at a level);
- model comparison: every loaded model on the current pair.

A panel puts a request (:class:`ManyClouds`, :class:`ManyImages`,
:class:`Corruptions`, :class:`AllModels`) with :meth:`StudyState.ask`; the
tab's worker computes it after the grounding and outside the atomic block
(:meth:`explorer.session.ClientSession.on_compute`) through
:mod:`iag.evaluation.studies`, on the context's cached cloud encodings (each cloud is
encoded once per model), then the scene shows it as a grid of offset copies
in place of the main view, each labelled (:class:`StudyScene`). While a study
is shown it follows the inputs: a new image, box, cloud or model re-runs it.

:func:`run_study` is the computation without any GUI, for tests and scripts.
:func:`explorer.panels.studies.build_studies_panel` is the head of the
Studies tab: what is shown, the grid's columns, and the way back to the main view.

Modules: :mod:`~explorer.studies.requests` (request and result types),
:mod:`~explorer.studies.titles`, :mod:`~explorer.studies.layout`,
:mod:`~explorer.studies.choosing` (dataset sets), :mod:`~explorer.studies.computing`,
:mod:`~explorer.studies.scene`, :mod:`~explorer.studies.controller` (one
client's studies) and :mod:`~explorer.studies.widgets` (controls the study tabs share).
"""

from explorer.studies.choosing import CLOUD_SETS, IMAGE_SETS, choose_clouds, choose_images
from explorer.studies.computing import cell_colours, prepare_image, run_study
from explorer.studies.controller import StudyState, study_state
from explorer.studies.layout import MAX_CELLS, GridLayout, camera_pose, grid_layout
from explorer.studies.requests import AllModels, Corruptions, ManyClouds, ManyImages, ShownCell, Study, StudyRequest
from explorer.studies.scene import StudyScene
from explorer.studies.titles import fit_titles, format_seconds, lead_title, short_title
from explorer.studies.widgets import HandPicked, follow_study_table

__all__ = [
    "follow_study_table",
    "HandPicked",
    "MAX_CELLS",
    "CLOUD_SETS",
    "IMAGE_SETS",
    "ShownCell",
    "Study",
    "ManyClouds",
    "ManyImages",
    "Corruptions",
    "AllModels",
    "StudyRequest",
    "GridLayout",
    "grid_layout",
    "choose_clouds",
    "choose_images",
    "prepare_image",
    "run_study",
    "cell_colours",
    "StudyScene",
    "camera_pose",
    "StudyState",
    "study_state",
    "format_seconds",
    "short_title",
    "fit_titles",
    "lead_title",
]
