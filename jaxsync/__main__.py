"""``python -m jaxsync`` is the ``jaxsync`` command."""

import sys

from .cli import main

sys.exit(main())
