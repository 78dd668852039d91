"""``python -m gproj_qp ...`` runs the ``gproj-qp`` command line."""

import sys

from .cli import main

sys.exit(main())
