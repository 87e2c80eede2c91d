"""How the simulation's numba kernels are compiled: one decorator, one cache policy.

numba is imported on first use, not when this module is, so that importing the settings or the
command limits stays light.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

log = logging.getLogger(__name__)

_F = TypeVar("_F", bound=Callable[..., Any])

# How every kernel is compiled: cached on disk (a fresh process loads machine code instead of
# compiling for seconds), releasing the GIL, and with numpy's error model (x / 0 gives inf or
# NaN as numpy does, instead of raising ZeroDivisionError).
JIT_OPTIONS: dict[str, Any] = {"cache": True, "nogil": True, "error_model": "numpy"}


def jit_fallback_cache_dir() -> Path:
    """Where numba caches when neither the package's ``__pycache__`` nor the user's cache folder
    is writable (a read-only install on a locked-down lab PC): a per-user folder in the temp
    directory, so the kernels compile once per boot there rather than in every process."""
    user = f"-{os.getuid()}" if hasattr(os, "getuid") else ""
    return Path(tempfile.gettempdir()) / f"swarm-study-numba{user}"


def jit(fn: _F) -> _F:
    """``numba.njit(**JIT_OPTIONS)``: the one place the simulation's kernels are compiled.

    numba is imported here, not at the top, so that importing this module (settings, command
    limits) stays light. numba caches next to the source, else in the user's cache folder
    (``NUMBA_CACHE_DIR`` overrides both); when none of them is writable it refuses to cache and
    raises at decoration, and then the cache goes to :func:`jit_fallback_cache_dir`.
    """
    import numba

    try:
        return cast(_F, numba.njit(**JIT_OPTIONS)(fn))
    except RuntimeError as exc:
        # numba.config's settings are set at import from the environment (no type stubs).
        if "cannot cache function" not in str(exc) or getattr(numba.config, "CACHE_DIR", None):
            raise
        fallback = jit_fallback_cache_dir()
        log.warning("no writable numba cache folder; caching compiled kernels in %s", fallback)
        setattr(numba.config, "CACHE_DIR", str(fallback))  # noqa: B010
        return cast(_F, numba.njit(**JIT_OPTIONS)(fn))


def import_numba_without_blas_probe() -> bool:
    """Import numba's array registry without importing ``scipy.linalg``; True if it did.

    ``numba.np.arraymath`` asks at import whether scipy's BLAS is there (``_HAVE_BLAS``), and the
    answer only picks how ``np.cov``/``np.corrcoef`` compute an inner product, which no kernel
    calls. Asking imports ``scipy.linalg``: 0.15 s of a 1 s ``swarm-study simulate``. While the
    registry is imported ``scipy.linalg`` reads as absent, so the answer is "no"; afterwards it
    imports as usual. Nothing changes when numba or scipy.linalg is already loaded.

    Only for a single-threaded command's own process (``app.process``): another thread that
    imported ``scipy.linalg`` in that moment would be refused it."""
    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules:
        return False
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]  # import reads it as absent
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        if sys.modules.get("scipy.linalg", 0) is None:
            del sys.modules["scipy.linalg"]
    return True
