"""``python -m identification.cli``: the ``ta40-calib`` command."""

import sys

from . import main

sys.exit(main())
