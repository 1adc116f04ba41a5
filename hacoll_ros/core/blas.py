"""
The BLAS threads of a hacoll process: one per process unless the user chose otherwise.

numpy and scipy each load their own OpenBLAS, which by default starts one thread per core and
lets them spin-wait for the next call. The planner's matrix products are small (a few
hundred rows), so a second BLAS thread brings nothing, and on a 2-core machine that also runs
the other nodes (or a second planner) the spinning threads take the core the other process
needs. Measured here (``benchmarks/bench_plan_service.py`` beside one other busy process):
the in-process occ_sdf plan took 140-196 ms median with the default threads and 39-42 ms with
one, the node's warm ``~/plan`` round trip 201-223 ms against 62 ms.

:func:`single_threaded_blas` limits every loaded BLAS to one thread through ``threadpoolctl``
(which finds the libraries numpy and scipy loaded, whatever their vendor). The node
executables, ``hacoll``, the benchmarks and the test suite call it; a library user decides for
their own process. Where ``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` or
``MKL_NUM_THREADS`` is set, the user's choice stands and nothing is changed.
"""

from __future__ import annotations

import logging
import os

LOG = logging.getLogger(__name__)

#: Environment variables by which a user chooses the BLAS threads themselves.
USER_VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')

_limits: list = []


def single_threaded_blas() -> bool:
    """
    Limit the BLAS libraries loaded in this process to one thread; True when limited.

    Also loads numpy's and scipy.linalg's BLAS first, so the limit covers both. False (and
    nothing changed) where one of :data:`USER_VARIABLES` is set. Later calls return the
    first call's answer.
    """
    if _limits:
        return bool(_limits[0])
    chosen = [name for name in USER_VARIABLES if os.environ.get(name)]
    if chosen:
        LOG.debug('BLAS threads left as %s chose', ', '.join(chosen))
        _limits.append(None)
        return False
    import numpy  # noqa: F401 - loads numpy's BLAS
    import scipy.linalg  # noqa: F401 - loads scipy's BLAS
    from threadpoolctl import threadpool_limits
    # kept: the limit lasts until restored, which nothing here does
    _limits.append(threadpool_limits(limits=1, user_api='blas'))
    return True
