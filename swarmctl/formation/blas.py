"""Keep OpenBLAS single-threaded for the formation design.

The design is many small dense factorizations (r <= a few hundred); on a shared 2-core machine a
second BLAS thread only adds contention (measured 4-5x slower). The environment variable works only
before numpy is imported, so this also sets the thread count of the already loaded OpenBLAS
builds of numpy and scipy through their exported setters. Process-wide: call it from entry points
(CLI commands, benchmarks, tests), not from library code.
"""

from __future__ import annotations

import ctypes
import glob
import os

_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")


def single_threaded_blas() -> int:
    """Set 1 BLAS thread where possible; returns how many libraries were set."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    done = 0
    try:  # imported here, after the variable is set: it takes effect only before numpy loads
        import numpy
        import scipy
    except ImportError:
        return 0
    dirs = [os.path.join(os.path.dirname(os.path.dirname(mod.__file__)), f"{name}.libs")
            for mod, name in ((numpy, "numpy"), (scipy, "scipy"))]
    for d in dirs:
        for path in glob.glob(os.path.join(d, "*openblas*.so*")):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for sym in _SETTERS:
                fn = getattr(lib, sym, None)
                if fn is not None:
                    fn(1)
                    done += 1
                    break
    return done
