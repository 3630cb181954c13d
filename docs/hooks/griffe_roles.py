"""A griffe extension of the API reference (mkdocs.yml): the package's docstrings name other
objects with Sphinx roles (``:func:`design```, ``:class:`~jaxsync.models.Scenario```),
which Markdown would print as they are written; they are rendered as code (the object's
name, or its last component for a ``~`` target)."""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|attr|data|mod|obj|exc|const):`(~?)([^`]+)`")


def _code(m: re.Match) -> str:
    name = m.group(2).strip()
    if m.group(1):
        name = name.rsplit(".", 1)[-1]
    return f"`{name}`"


class SphinxRoles(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = ROLE.sub(_code, obj.docstring.value)
