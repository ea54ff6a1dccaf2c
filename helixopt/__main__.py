"""``python -m helixopt`` runs the command line."""

import sys

from helixopt.cli import main

sys.exit(main())
