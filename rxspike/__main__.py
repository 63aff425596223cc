"""``python -m rxspike``: the command line (same as the ``rxspike`` script)."""

import sys

from rxspike.cli import main

sys.exit(main())
