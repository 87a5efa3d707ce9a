"""BLAS on one thread while planning.

The planner's linear algebra is small (a 168×168 Cholesky factor, a 156×96 matrix product per
window): OpenBLAS splitting it over threads gains nothing, and on a loaded machine the threads
wait for each other (measured on the 2-core machine under load: one 152×152 Cholesky factor
took 250 ms on two threads, 0.1 ms on one). `single_threaded_blas` limits every BLAS that numpy
and scipy loaded to one thread for its block (threadpoolctl) and restores the setting after.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from typing import Any

_controller: Any = None
_state = threading.local()


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[None]:
    """BLAS limited to one thread inside the block (re-entrant; nested blocks cost nothing)."""
    global _controller
    depth = getattr(_state, "depth", 0)
    if depth:
        _state.depth = depth + 1
        try:
            yield
        finally:
            _state.depth = depth
        return
    if _controller is None:
        import scipy.linalg  # noqa: F401  (load scipy's own BLAS before the controller looks)
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    _state.depth = 1
    try:
        with _controller.limit(limits=1, user_api="blas"):
            yield
    finally:
        _state.depth = 0
