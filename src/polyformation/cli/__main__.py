"""``python -m polyformation.cli`` is ``polyform`` (as ``python -m polyformation`` is)."""

import sys

from . import main

if __name__ == "__main__":
    sys.exit(main())
