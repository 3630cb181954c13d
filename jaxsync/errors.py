"""Exceptions that the command line turns into one-line ``error: ...`` messages.

Every error raised for bad input or a refused design derives from :class:`JaxsyncError`;
its message is a single line naming the cause and what to do about it.
"""


class JaxsyncError(Exception):
    """Base class: bad input or a design that cannot be built (exit status 2 in the CLI)."""


class ScenarioError(JaxsyncError):
    """A scenario or study file (or an in-memory model) is malformed."""


class ArgumentError(JaxsyncError, ValueError):
    """An argument of a Python API call is not one the function takes (a value of the
    wrong type or out of range); also a ValueError, the type Python's own functions raise
    for such a value."""


class StructureError(JaxsyncError):
    """An agent or target model fails a necessary structural condition (docs/math.md
    sections 3 and 4)."""


class DesignError(JaxsyncError):
    """The protocol cannot be designed or certified as requested (docs/math.md sections 5
    and 6)."""


class KernelBuildError(JaxsyncError):
    """The compiled CPU kernel (:mod:`jaxsync.sim.kernel`) cannot be built or loaded: no C++
    compiler, a compiler error, or a library that does not load."""


class MissingDependencyError(JaxsyncError):
    """An optional package that the request needs is not installed (the message names the
    extra that installs it: ``jaxsync[formats]``, ``jaxsync[dask]``)."""


class NumericalWarning(UserWarning):
    """Numerical trouble that did not stop the computation (ill-conditioning, ...)."""

