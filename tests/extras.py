"""Optional test dependencies: a test that needs a package of an extra imports it with
:func:`need`, which skips where the package is missing, except in CI (``CI=true``), whose
.ci/run installs the ``test`` and ``docs`` extras: there a missing package fails the test
instead of skipping it silently."""

import importlib
import os

import pytest


def need(module: str, extra: str = "docs"):
    """``module``, imported; skip without it (fail in CI)."""
    try:
        return importlib.import_module(module)
    except ImportError:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"{module} is missing in CI; .ci/run installs the '{extra}' extra")
        pytest.skip(f"{module} is not installed (pip install -e '.[{extra}]')")
