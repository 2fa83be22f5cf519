"""``python -m regionform``: the same command line as ``regionform``."""

import sys

from .cli import main

sys.exit(main())
