"""One BLAS thread for the command line, standard library only: set before numpy is imported.

numpy's and scipy's OpenBLAS start a pool of threads, one per core, when the library is
loaded, and the pool's threads wait for work by spinning. dieselz's matrices are 2x2 to
about 8x8 in batches, which OpenBLAS never splits across threads (LAPACK's batched calls in
numpy run one matrix at a time), so the pool only costs: on this project's 2-core machine,
``import numpy`` took 0.16 s of wall and 0.24 s of CPU with it and 0.11 s and 0.09 s without,
and ``dieselz design --no-plots`` 0.30 s against 0.20 s (medians, measured side by side).

OpenBLAS reads its thread count once, at load, from OPENBLAS_NUM_THREADS, else
GOTO_NUM_THREADS, else OMP_NUM_THREADS (OpenBLAS's ``openblas_read_env``). So the console
script (``dieselz.cli.run``) calls ``single_blas_thread`` before any command imports numpy,
and only where the user has set none of the three: a user's own setting is kept. A process-
wide setting, so the library itself never makes it; worker processes inherit it.
"""

from __future__ import annotations

import os

BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def single_blas_thread(environ=os.environ) -> bool:
    """Ask OpenBLAS for one thread unless one of BLAS_THREAD_VARIABLES is set; True if set."""
    if any(environ.get(name) for name in BLAS_THREAD_VARIABLES):
        return False
    environ["OPENBLAS_NUM_THREADS"] = "1"
    return True
