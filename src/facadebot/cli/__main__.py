"""``python -m facadebot.cli``: the same as the ``facadebot`` command."""

import sys

from facadebot.cli import main

sys.exit(main())
