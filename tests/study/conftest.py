"""Fixtures of the study tests: one small synthetic study for the tests that read a demo's output.

The demo test (``test_study_demo.py``) and the BIDS export test (``test_bids.py``) both need a
2-participant ``swarm-study demo`` whose runs are all on the short practice course; they used to
fly one each. :func:`small_demo` flies it once per test process and hands out the result; its
users only read it (participants opened with ``write=False``, exports and reports written to
their own folders), except that an export keeps its ``sub-`` label ledger in the results root
(``bids-labels.json``, as it does in any study), so tests look at participant files only.
"""

from __future__ import annotations

import pytest

from study.records.protocol import ProtocolSettings
from study.synthetic.demo import DemoResult, DemoSettings, run_demo

# All runs on the short practice course keep the study quick; the export and the demo's own
# checks rely only on the run-folder contract, not on the recorded courses.
FAST = ProtocolSettings(recorded_courses=("practice", "practice"))
SMALL_DEMO = DemoSettings(participants=2, seed=5, workers=2, free_practice_s=1.0, protocol=FAST)


@pytest.fixture(scope="session")
def small_demo_settings() -> DemoSettings:
    return SMALL_DEMO


@pytest.fixture(scope="session")
def small_demo(
    small_demo_settings: DemoSettings, tmp_path_factory: pytest.TempPathFactory
) -> DemoResult:
    """The 2-participant demo of :data:`SMALL_DEMO` (two worker processes), run once."""
    return run_demo(tmp_path_factory.mktemp("small-demo"), small_demo_settings)
