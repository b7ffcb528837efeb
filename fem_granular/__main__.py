"""``python -m fem_granular`` is the ``fem-granular`` command."""

import sys

from .cli import main

sys.exit(main())
