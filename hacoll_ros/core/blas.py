"""
The BLAS threads of a hacoll process: one per process unless the user chose otherwise.

numpy and scipy each load their own OpenBLAS, which by default starts one thread per core and
lets them spin-wait for the next call. The planner's matrix products are small (a few
hundred rows), so a second BLAS thread brings nothing, and on a 2-core machine that also runs
the other nodes (or a second planner) the spinning threads take the core the other process
needs. Measured here (``benchmarks/bench_plan_service.py`` beside one other busy process):
the in-process occ_sdf plan took 140-196 ms median with the default threads and 39-42 ms with
one, the node's warm ``~/plan`` round trip 201-223 ms against 62 ms.

:func:`single_threaded_blas` limits every BLAS loaded so far to one thread through
``threadpoolctl`` (which finds the libraries, whatever their vendor) and sets
``OPENBLAS_NUM_THREADS=1`` for the ones loaded later (scipy's own OpenBLAS reads it when it
loads) and for the processes this one starts (``HACOLL_BLAS=single`` marks it as set here, not
by the user). The node executables, ``hacoll``, the benchmarks and the test suite call it; a
library user decides for their own process. Where the user set ``OPENBLAS_NUM_THREADS``,
``OMP_NUM_THREADS`` or ``MKL_NUM_THREADS``, their choice stands and nothing is changed.
"""

from __future__ import annotations

import logging
import os

LOG = logging.getLogger(__name__)

#: Environment variables by which a user chooses the BLAS threads themselves.
USER_VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')

#: Set (to ``single``) where this module set ``OPENBLAS_NUM_THREADS``, so that a process
#: started from one that called :func:`single_threaded_blas` limits its BLAS too.
MARKER = 'HACOLL_BLAS'

_limits: list = []


def single_threaded_blas() -> bool:
    """
    Limit this process's BLAS libraries to one thread; True when limited.

    The ones loaded already (numpy's, imported here) through ``threadpoolctl``, the ones
    loaded later through ``OPENBLAS_NUM_THREADS`` (module notes). False, and nothing
    changed, where the user set one of :data:`USER_VARIABLES`. Later calls return the first
    call's answer.
    """
    if _limits:
        return bool(_limits[0])
    ours = os.environ.get(MARKER) == 'single'
    chosen = [name for name in USER_VARIABLES if os.environ.get(name)]
    if chosen and not ours:
        LOG.debug('BLAS threads left as %s chose', ', '.join(chosen))
        _limits.append(None)
        return False
    os.environ['OPENBLAS_NUM_THREADS'] = '1'        # BLAS libraries loaded from now on
    os.environ[MARKER] = 'single'
    import numpy  # noqa: F401 - loads numpy's BLAS
    from threadpoolctl import threadpool_limits
    # kept: the limit lasts until restored, which nothing here does
    _limits.append(threadpool_limits(limits=1, user_api='blas'))
    return True
