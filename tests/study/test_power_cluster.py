"""A power pool on a dask.distributed cluster (study/synthetic/cluster.py): the same seeds give
the pool built here byte for byte, and a worker killed mid-pool loses nothing (its
participants are simulated again). The cluster is a LocalCluster of two worker processes."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest
from sprint import SPRINT

from core.errors import ConfigError
from study.synthetic import cluster, power

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.slow


SIZE = 6  # two workers both busy when one is killed


@pytest.fixture(scope="module")
def settings(tmp_path_factory: pytest.TempPathFactory) -> power.PoolSettings:
    course = tmp_path_factory.mktemp("course") / "sprint.toml"
    course.write_text(SPRINT, encoding="utf-8")
    return power.PoolSettings(
        size=SIZE, seed=3, recorded_courses=(str(course), str(course)),
        practice_course=str(course), workers=2,
    )  # fmt: skip


@pytest.fixture(scope="module")
def pool_here(settings: power.PoolSettings, tmp_path_factory: pytest.TempPathFactory) -> power.Pool:
    """The pool built in worker processes of this machine."""
    return power.build_pool(tmp_path_factory.mktemp("here") / "pool", settings)


@pytest.fixture(scope="module")
def local_cluster(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """Two worker processes, one thread each; their temporary folders in a folder of the
    test's (the workers are started with TMPDIR set to it)."""
    worker_tmp = tmp_path_factory.mktemp("worker-tmp")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("TMPDIR", str(worker_tmp))
        with distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as lc:
            yield lc, worker_tmp


def test_a_pool_on_a_cluster_is_byte_for_byte_the_pool_built_here(
    tmp_path: Path, local_cluster, pool_here: power.Pool, settings: power.PoolSettings
) -> None:  # type: ignore[no-untyped-def]
    lc, worker_tmp = local_cluster
    there = power.build_pool(tmp_path / "there", settings, scheduler=lc.scheduler_address)
    assert there.folder is not None and pool_here.folder is not None
    assert (pool_here.folder / "pool.csv").read_bytes() == (there.folder / "pool.csv").read_bytes()
    assert there.manifest["scheduler"] == lc.scheduler_address
    assert not pool_here.manifest["scheduler"]
    assert there.manifest["runs"] == pool_here.manifest["runs"]
    assert list(worker_tmp.iterdir()) == []  # each task removed its own results root


def test_a_killed_worker_s_participants_are_simulated_again(
    tmp_path: Path, local_cluster, pool_here: power.Pool, settings: power.PoolSettings
) -> None:  # type: ignore[no-untyped-def]
    """One worker is SIGKILLed while the pool runs (both are busy: 6 participants, 2 workers):
    the pool is still complete and equal to the one built here. (Runs after the test above:
    the cluster's nanny has restarted the killed worker by the end.)"""
    lc, worker_tmp = local_cluster
    killed: list[int] = []

    def kill_one(phase: str, i: int, n: int) -> None:
        # After the first participant: a participant in progress has its results root in the
        # workers' temporary folder, named after its worker's pid; that worker is killed.
        if killed:
            return
        walking = sorted(worker_tmp.glob("swarm-pool-*"))
        assert walking, "no participant in progress to kill"
        pid = int(walking[0].name.split("-")[2])
        killed.append(pid)
        _kill(pid)

    there = power.build_pool(tmp_path / "there", settings, kill_one, scheduler=lc.scheduler_address)
    assert killed and there.folder is not None and pool_here.folder is not None
    assert (pool_here.folder / "pool.csv").read_bytes() == (there.folder / "pool.csv").read_bytes()
    assert there.size == SIZE
    # The killed worker's participant left its half-walked results root behind (nobody could
    # remove it), and was walked again, whole, on a worker that lived. (Results the killed
    # worker still held are recomputed by the scheduler as well; such a walk may still be
    # finishing on a live worker, and removes its own root when it ends.)
    mine = f"swarm-pool-{killed[0]}-"
    deadline = time.monotonic() + 60
    while True:
        left = sorted(p.name for p in worker_tmp.iterdir())
        if all(name.startswith(mine) for name in left) or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert len(left) == 1 and left[0].startswith(mine), left


def _kill(pid: int) -> None:
    import signal

    if sys.platform != "win32":
        os.kill(pid, signal.SIGKILL)
    else:  # pragma: no cover - the tests run on Linux
        os.kill(pid, signal.SIGTERM)


def test_a_scheduler_address_is_checked() -> None:
    assert cluster.check_scheduler(" tcp://10.0.0.5:8786 ") == "tcp://10.0.0.5:8786"
    for bad in ("10.0.0.5:8786", "http://host:8786", "tcp://", ""):
        with pytest.raises(ConfigError, match="tcp://host:8786"):
            cluster.check_scheduler(bad)
    with pytest.raises(ConfigError, match="keep_runs"):
        power.simulate_pool_table(
            power.PoolSettings(size=2), Path("unused"), scheduler="tcp://h:1", keep_runs=True
        )


def test_an_unreachable_scheduler_is_one_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(ConfigError, match=r"cannot reach tcp://127\.0\.0\.1:9"):
        cluster.map_tasks(abs, [(1,)], workers=1, scheduler="tcp://127.0.0.1:9")
