"""``python -m jaxsync`` is the ``jaxsync`` command."""

from .cli import entry

entry()
