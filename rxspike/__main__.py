"""``python -m rxspike``: the command line (same as the ``rxspike`` script)."""

import sys

try:
    from rxspike.cli import main
except KeyboardInterrupt:  # Ctrl-C while the libraries load: one line, as in main()
    print("\nrxspike: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
