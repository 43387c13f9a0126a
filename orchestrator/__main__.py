"""``python -m orchestrator`` -- the same commands as the ``ga-walker`` console script."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
