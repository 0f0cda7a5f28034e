"""``python -m cadel`` runs the command line."""

import sys

from cadel.cli.main import main

sys.exit(main())
