"""``python -m taichi_shrink ...``: the ``taichi-shrink`` command line, for an environment
whose console scripts are not on the PATH."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
