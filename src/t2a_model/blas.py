"""One BLAS thread around the product's small matrix work (generation, the retrieval's sentence states,
the retargeter).

NumPy's (and SciPy's) OpenBLAS starts one thread per core. On matrices this small the threads cost more
than they save, and on a machine whose cores are busy they wait for each other: the encoder's batch of the
3,061 training captions took 10 x longer with OpenBLAS's 2 threads than with 1 on a loaded 2-core EPYC
(bench/bench_blas_threads.py). :func:`one_blas_thread` limits BLAS to one thread for the calls inside it and
then gives the caller's setting back: a library does not change its caller's process settings. Nested and
concurrent uses share one limit, taken by the first to enter and restored by the last to leave.

That is enough in the thread that set OpenBLAS's threads first (the main thread: a script, a test, a model
loading), not in the others: OpenBLAS 0.3.31 (scipy-openblas) ignores a thread count set from another thread
once the main thread has set one (measured: a worker's ``set_num_threads(1)`` after the main thread's (2)
left 2 in force, reported and used). The nodes do their generation and retargeting on worker threads
(``t2a_ros.run.LatestWork``), so their entry point takes the process-wide :func:`program_one_blas_thread`
in the main thread: a program's choice, made by the program, never by this library on its own.

Imports numpy and threadpoolctl only (every node takes it through ``t2a_ros.run``, the bridge too, which imports no torch).
"""

from __future__ import annotations

import sys
import threading
from contextlib import contextmanager

from threadpoolctl import ThreadpoolController

_lock = threading.Lock()
_controllers: dict[bool, ThreadpoolController] = {}
_depth = 0
_limiter = None


def controller() -> ThreadpoolController:
    """The process's threadpoolctl controller, created once; again once SciPy's linear algebra (its own
    OpenBLAS) has been loaded, since a controller only sees the libraries loaded when it was made."""
    key = "scipy.linalg" in sys.modules
    c = _controllers.get(key)
    if c is None:
        import numpy  # noqa: F401  (its BLAS must be loaded before the controller looks)

        c = _controllers[key] = ThreadpoolController()
    return c


@contextmanager
def one_blas_thread():
    """Run the body with one BLAS thread (NumPy's and SciPy's OpenBLAS); the threads before are restored
    when the last of nested or concurrent bodies leaves."""
    global _depth, _limiter
    with _lock:
        if _depth == 0:
            _limiter = controller().limit(limits=1, user_api="blas")
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _limiter.restore_original_limits()
                _limiter = None


@contextmanager
def program_one_blas_thread():
    """One BLAS thread for the whole process while the body runs, taken in the calling (main) thread, for
    a program's entry point only (the nodes' ``t2a_ros.run.spin_node``); the setting before is restored
    at the end. NumPy's and SciPy's linear algebra are loaded first, so that both OpenBLAS copies are
    limited."""
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401

    with _lock:
        limiter = controller().limit(limits=1, user_api="blas")
    try:
        yield
    finally:
        with _lock:
            limiter.restore_original_limits()
