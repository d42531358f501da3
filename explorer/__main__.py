"""``python -m explorer``: the same as the ``iag-explore`` command."""

import sys

from explorer.launch import main

sys.exit(main())
