"""``python -m fem_granular.cli`` is the ``fem-granular`` command."""

import sys

from . import main

sys.exit(main())
