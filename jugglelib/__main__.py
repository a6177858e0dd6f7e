"""``python -m jugglelib``: see :mod:`jugglelib.cli`."""

import sys

from jugglelib.cli import main

if __name__ == "__main__":
    sys.exit(main())
