"""``python -m helixopt`` runs the command line."""

import sys

from helixopt.studio.cli import main

if __name__ == "__main__":  # not when a spawned worker imports it as ``__mp_main__``
    sys.exit(main())
