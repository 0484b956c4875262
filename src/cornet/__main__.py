"""``python -m cornet`` is the ``cornet`` command (``torchrun -m cornet train ...`` starts it)."""

import sys

from cornet.cli import main

sys.exit(main())
