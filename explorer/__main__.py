"""``python -m explorer``: the same as the ``iag-explore`` command."""

import sys

from explorer.app import main

sys.exit(main())
