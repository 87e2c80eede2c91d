"""Shared fixtures. Tests run headless: Qt offscreen, OpenGL through EGL software rendering.

Every test is checked for what it leaves behind (napari's ``conftest.py`` does the same): a
Python thread it started that is still alive, a run QThread still running, or a top-level Qt
widget that still exists after the test's own teardown (qtbot's included) fails the test.
Garbage is collected right there, on the main thread and with no worker running, so that Qt
objects held in reference cycles are destroyed at a known point, never later by a collection
that another test's thread or event filter happens to trigger. A test that uses Qt (pytest-qt's
``qapp`` or ``qtbot``) runs with automatic collection off, so that no collection starts inside
it at all, in a worker thread or in the middle of an event.

That full collection after every test walks only what the tests made: the objects that exist
once the tests are collected (the imported modules of numpy, pandas, Qt, the packages: some
hundred thousand) are frozen first (``gc.freeze``), as the console script freezes its start-up.
They were alive before any test ran, so no test's garbage is among them; a full pass over them
after each test was a third of the CPU time of the quick tests.
"""

from __future__ import annotations

import gc
import os
import sys
import threading
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import pytest

# Threads of libraries that live as long as the process and are not a test's to stop.
PROCESS_THREADS = ("pydevd", "ThreadPoolExecutor", "QDBus", "pylsl", "asyncio_", "lsl_")
JOIN_GRACE_S = 3.0
_frozen_at_start = False  # set once the start-up objects are frozen


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--hardware", action="store_true", help="run tests that need real devices")


def pytest_collection_finish(session: pytest.Session) -> None:
    """Freeze the start-up objects (see the module docstring); the leak check keeps them
    frozen (:func:`_keep_frozen`)."""
    global _frozen_at_start
    gc.collect()
    gc.freeze()
    _frozen_at_start = True


def _keep_frozen() -> None:
    """Freeze again after a test that thawed the start-up objects (the console's
    ``GuiRuntime`` freezes the heap for a run and ``gc.unfreeze()`` gives back everything,
    ours included). Called right after a full collection: what is frozen then is alive, so
    only objects that session or module fixtures drop later can outlive their use (memory, not
    a leak the check looks for)."""
    if _frozen_at_start and gc.get_freeze_count() == 0:
        gc.freeze()


def _uses_qt(item: pytest.Item) -> bool:
    names = getattr(item, "fixturenames", ())
    return "qapp" in names or "qtbot" in names


# Tests that take more than a few seconds although their files do not say so (each measured at
# 3 s or more with the machine busy; ``make test-quick`` leaves them out): node id prefixes.
SLOW_ELSEWHERE = (
    "tests/test_types.py::",  # mypy over the Qt-free layers
    "tests/test_course.py::test_fuzzed_courses",
    "tests/test_cli_fast.py::test_the_kernels_load_from_the_cache_in_a_fresh_process",
    "tests/test_cli_fast.py::test_an_unwritable_cache_falls_back",
    "tests/test_portability.py::test_no_platform_only_call",
    "tests/study/test_power.py::test_power_command_on_a_small_simulated_pool",
    "tests/study/test_power.py::test_figure_has_a_panel_per_family",
    "tests/study/test_power.py::test_power_of_planted_effects_and_of_a_planted_null",
    "tests/study/test_power.py::test_resampled_tests_equal_signed_rank_test_and_compare",
    "tests/study/test_report_figures.py::",  # every figure of a 3-participant study
    "tests/study/test_study_records_fuzz.py::",  # hypothesis over the record files
    "tests/study/test_study_stats.py::test_weighted_tlx_ties_are_kept",
    "tests/study/test_study_stats.py::test_collection_yield_ties_are_kept",
    "tests/study/test_demo_children.py::test_kill_9_of_the_demo",
    "tests/study/test_fit.py::test_the_evaluators_table_is_the_pools",
    "tests/study/test_fit.py::test_blocks_are_flown_again_only_when_what_they_depend_on_changes",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.startswith(SLOW_ELSEWHERE):
            item.add_marker(pytest.mark.slow)
    _slow_files_first(items)
    if config.getoption("--hardware"):
        return
    skip = pytest.mark.skip(reason="needs real hardware; run with --hardware")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


def _slow_files_first(items: list[pytest.Item]) -> None:
    """Run the test files that hold a ``slow`` test first, each file's tests in their order.

    ``make test`` hands whole files to its worker processes (pytest-xdist ``--dist loadfile``)
    in this order; started last, a file that flies whole studies would be the only thing left
    running at the end while the other worker sits idle."""
    slow = {item.path for item in items if item.get_closest_marker("slow") is not None}
    items.sort(key=lambda item: item.path not in slow)  # stable: False (slow) first


def _qt_app():  # the QApplication if Qt was imported and one exists
    if "PySide6.QtWidgets" not in sys.modules:
        return None
    from PySide6.QtWidgets import QApplication

    return QApplication.instance()


def _top_level_widgets() -> dict[int, str]:
    app = _qt_app()
    if app is None:
        return {}
    from PySide6.QtWidgets import QApplication

    out = {}
    for w in QApplication.topLevelWidgets():
        # Qt's own helpers (tooltips, menus' shadows) are not a test's widgets.
        if w.objectName().startswith("qt_") or type(w).__name__ in ("QTipLabel", "QMenu"):
            continue
        out[id(w)] = f"{type(w).__name__}({w.objectName() or w.windowTitle()!r})"
    return out


def _flush_qt_deletions() -> None:
    app = _qt_app()
    if app is None:
        return
    from PySide6.QtCore import QCoreApplication, QEvent

    for _ in range(3):
        QCoreApplication.sendPostedEvents(None, QEvent.Type.DeferredDelete)
        QCoreApplication.processEvents()


def _live_threads(before: set[int]) -> list[threading.Thread]:
    return [
        t
        for t in threading.enumerate()
        if t.ident not in before
        and t is not threading.current_thread()
        and t.is_alive()
        and not t.name.startswith(PROCESS_THREADS)
        # Python's record of a foreign (Qt) thread that ran Python code stays "alive" for
        # good; run QThreads are checked through app.workers instead.
        and not isinstance(t, threading._DummyThread)
    ]


def _running_run_threads() -> list[str]:
    workers = sys.modules.get("app.workers")
    if workers is None:
        return []
    return [t.name for t in workers.live_run_threads() if t.is_running()]


@pytest.fixture(autouse=True)
def no_leaks(request: pytest.FixtureRequest):
    """Fail a test that leaves threads, run QThreads or top-level widgets alive."""
    threads_before = {t.ident for t in threading.enumerate()}
    widgets_before = set(_top_level_widgets())
    qt_test = _uses_qt(request.node)
    gc_was_enabled = gc.isenabled()
    if qt_test:
        gc.disable()
    yield
    _flush_qt_deletions()
    gc.collect()
    _flush_qt_deletions()
    _keep_frozen()
    deadline = time.monotonic() + JOIN_GRACE_S
    while (_live_threads(threads_before) or _running_run_threads()) and time.monotonic() < deadline:
        time.sleep(0.01)
    problems = []
    threads = _live_threads(threads_before)
    if threads:
        problems.append("threads still running: " + ", ".join(t.name for t in threads))
    runs = _running_run_threads()
    if runs:
        problems.append("run QThreads still running: " + ", ".join(runs))
    widgets = {k: v for k, v in _top_level_widgets().items() if k not in widgets_before}
    if widgets:
        problems.append("top-level widgets still alive: " + ", ".join(sorted(widgets.values())))
    if qt_test and gc_was_enabled:
        gc.enable()  # only now: a leaked thread above was waited for with collection off
    if problems:
        pytest.fail(f"{request.node.nodeid} leaked: " + "; ".join(problems), pytrace=False)
