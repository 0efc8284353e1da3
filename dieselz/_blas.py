"""One BLAS thread for the command line, standard library only: set before numpy is imported.

numpy's and scipy's OpenBLAS start a pool of threads, one per core, when the library is
loaded, and the pool's threads wait for work by spinning. dieselz's matrices are 2x2 to
about 8x8 in batches, which OpenBLAS never splits across threads (LAPACK's batched calls in
numpy run one matrix at a time), so the pool only costs CPU: on this project's 2-core
machine ``import numpy`` took 273-283 ms of CPU with it and 164-182 ms without (perf stat,
10 runs each, interleaved), in the same wall time, 0.17-0.19 s; ``dieselz design
--no-plots`` 0.1 s less CPU, its wall time on an idle machine unchanged. The other core is
then free for whatever else runs (the second sweep worker, another dieselz).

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
