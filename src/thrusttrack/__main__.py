"""``python -m thrusttrack`` is the ``thrusttrack`` command."""

import sys

from .cli import main

sys.exit(main())
