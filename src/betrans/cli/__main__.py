"""``python -m betrans.cli``: the ``betrans`` command."""

import sys

from betrans.cli import main

sys.exit(main())
