"""A study day in one console: a replaced run page gives back its run at once (issue 11,
finding 13). Qt deletes the old page only when control returns to the event loop, which a
nested wait (or a long run of clicks) may not reach; the console must not keep every run's
loop, simulation and monitor buffers alive until then."""

from __future__ import annotations

import pytest

from app.scripted import ScriptedSession
from widgets.monitor import TRAIL_INITIAL
from widgets.runpage import RunPage

pytestmark = pytest.mark.gui


def test_a_replaced_run_page_gives_back_its_run_and_buffers(make_console, tmp_path) -> None:
    window = make_console(tmp_path / "root")
    script = ScriptedSession(window, seed=4)
    script.register()
    while not window.session.step.is_run:
        script.do_step()
    controller = window.session.runs
    page = window.current_page()
    assert isinstance(page, RunPage)
    script.do_step()  # flies the run; the next step's page replaces this one
    assert window.current_page() is not page
    assert window.session.runs is not controller
    # The run is let go of now, although Qt has not deleted the page yet.
    assert controller.job is None and not controller.timer.isActive()
    view = page.monitor.view
    assert len(view.trail) == TRAIL_INITIAL and view.trail_n == 0 and view._static is None


def test_the_trail_grows_as_it_needs(qtbot) -> None:
    import numpy as np

    from sim.course import load_course
    from widgets.monitor import TRAIL_STEP_M, TopView

    view = TopView()
    qtbot.addWidget(view)
    view.set_course(load_course("course1"))
    for k in range(TRAIL_INITIAL + 10):
        view.append_trail(np.array([k * 2 * TRAIL_STEP_M, 0.0, 5.0]))
    assert view.trail_n == TRAIL_INITIAL + 10 and len(view.trail) == 2 * TRAIL_INITIAL
    assert np.isfinite(view.trail[: view.trail_n]).all()
    assert np.isnan(view.trail[view.trail_n :]).all()
