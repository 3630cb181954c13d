"""One BLAS thread for the design's small dense linear algebra.

The design's matrices are a few rows (a 3 x 3 CARE, Chebyshev-collocation eigenproblems
of a few dozen rows): OpenBLAS's threads cost more to start and join than such a product
or factorisation takes. :func:`one_blas_thread` limits every loaded BLAS to one thread for
the duration of a ``with`` block (or a decorated call) and restores the previous counts
after it (threadpoolctl), so nothing outside the design work is affected.
"""

from __future__ import annotations

import functools

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread", "single_blas_thread"]


@functools.cache
def _controller() -> ThreadpoolController:
    """The BLAS libraries the design computes with: NumPy's, SciPy's and slycot's (each
    wheel brings its own OpenBLAS). SciPy and slycot are imported where they compute (a
    cached design loads without them), so they are imported here first: a controller made
    before would not see their libraries, which would run on all cores. The libraries are
    looked up once per process."""
    import scipy.linalg  # noqa: F401
    import slycot  # noqa: F401
    return ThreadpoolController()


def one_blas_thread():
    """Context manager: every BLAS library of the design on one thread inside it."""
    return _controller().limit(limits=1, user_api="blas")


def single_blas_thread(fn):
    """Decorator: ``fn`` runs inside :func:`one_blas_thread`."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return fn(*args, **kwargs)
    return wrapper
