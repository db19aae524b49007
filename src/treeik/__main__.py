"""``python -m treeik`` runs the ``treeik`` command."""

import sys

from treeik.cli import main

sys.exit(main())
