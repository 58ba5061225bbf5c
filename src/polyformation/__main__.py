"""``python -m polyformation`` is ``polyform``."""

from .cli import main

if __name__ == "__main__":
    main()
