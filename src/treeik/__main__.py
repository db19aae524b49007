"""``python -m treeik`` runs the ``treeik`` command."""

import sys

from treeik.cli import main

if __name__ == "__main__":
    sys.exit(main())
