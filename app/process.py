"""The command's own process: what only a whole ``swarm-study`` process may do.

Tests call :func:`app.cli.main` inside their own process; the console script
(:func:`app.cli.entry`) marks the process as the command's own first, and only then does
:func:`startup_done` freeze the collector. ``gc.freeze`` moves every object made so far (numba's
compiler, llvmlite, the loaded kernels: some hundred thousand) out of the collector's reach, so
neither the loop's full collections nor the interpreter's final ones walk them again; in a test
process it would keep garbage of earlier tests alive.
"""

from __future__ import annotations

import gc

_own = False


def own_process() -> None:
    """Called once by the console script before the command runs."""
    global _own
    _own = True


def light_start() -> None:
    """Before a command imports the simulation, in the command's own process only: the git
    commit for the run's provenance is asked in the background, and numba is imported without
    scipy's BLAS probe (:func:`sim.jit.import_numba_without_blas_probe`)."""
    if _own:
        from sim.jit import import_numba_without_blas_probe
        from sim.provenance import prefetch_git_sha

        prefetch_git_sha()
        import_numba_without_blas_probe()


def startup_done() -> None:
    """The command's start-up (imports, kernel loads) is over: freeze what it made, if this is
    the command's own process."""
    if _own:
        gc.freeze()
