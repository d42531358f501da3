"""The Studies tab (compatibility home): the tab's builder and every name this module had.

The studies themselves live in :mod:`explorer.studies`; this module keeps
``from explorer.panels.studies import X`` working.
"""

from explorer.studies import *  # noqa: F401,F403
from explorer.studies import __all__  # noqa: F401
