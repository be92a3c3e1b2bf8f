"""``python -m warpdem``: the command line of :mod:`warpdem.cli`."""
import sys

from .cli import main

sys.exit(main())
