"""``python -m sqp_tan.compare``: the solver comparison (as ``sqp-tan compare``)."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
