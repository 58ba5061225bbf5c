"""``python -m polyformation`` is ``polyform``."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
