"""The git commit in every run folder's ``software`` block: a source checkout's, never that of a
work tree an installed wheel happens to sit in."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim import provenance

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


@pytest.fixture
def repo(tmp_path: Path) -> Iterator[Path]:
    def git(*args: str) -> None:
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'x'\n", encoding="utf-8")
    (tmp_path / "site-packages").mkdir()
    git("add", "pyproject.toml")
    git("-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-q", "-m", "x")
    provenance._git_sha.cache_clear()
    yield tmp_path
    provenance._git_sha.cache_clear()


def test_a_checkout_reports_its_commit(repo: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(provenance, "_ROOT", repo)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True)
    assert provenance.git_sha() == head.stdout.strip()
    provenance._git_sha.cache_clear()
    (repo / "pyproject.toml").write_text("[project]\nname = 'y'\n", encoding="utf-8")
    assert provenance.git_sha() == head.stdout.strip() + "-dirty"


def test_an_installed_wheel_inside_a_work_tree_reports_none(
    repo: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(provenance, "_ROOT", repo / "site-packages")  # a .venv in a checkout
    assert provenance.git_sha() is None


def test_a_prefetched_commit_is_the_one_asked_for(
    repo: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The console script asks git in the background; a caller meanwhile waits for that answer
    instead of asking again."""
    monkeypatch.setattr(provenance, "_ROOT", repo)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True)
    calls: list[list[str]] = []
    real_run = subprocess.run

    def counting_run(argv: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
        calls.append(argv)
        return real_run(argv, **kw)  # type: ignore[call-overload, no-any-return]

    monkeypatch.setattr(provenance.subprocess, "run", counting_run)
    thread = provenance.prefetch_git_sha()
    assert provenance.git_sha() == head.stdout.strip()
    thread.join(30.0)
    assert not thread.is_alive() and len(calls) == 2  # rev-parse and status, once
