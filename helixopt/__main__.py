"""``python -m helixopt`` runs the command line."""

import sys

from helixopt.studio.cli import main

sys.exit(main())
