"""jaxsync's version (the one in pyproject.toml), on its own so that every layer can read
it without importing the package's face."""

__version__ = "0.1.0"
