"""Build the regionform FMU: ``python build_fmu.py [--robots N] [--output PATH]``."""

import sys

from regionform.cli import main

if __name__ == "__main__":
    sys.exit(main(["build", *sys.argv[1:]]))
