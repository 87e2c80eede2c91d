"""What produced a file: the software version and the git commit, for every run folder."""

from __future__ import annotations

import functools
import logging
import platform
import subprocess
import threading
from importlib import metadata
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)
_ROOT = Path(__file__).resolve().parent.parent


_sha_lock = threading.Lock()


def git_sha() -> str | None:
    """The commit of the source tree (:func:`_git_sha`), asked once per process; a caller
    waits for a :func:`prefetch_git_sha` still asking."""
    with _sha_lock:
        return _git_sha()


def prefetch_git_sha() -> threading.Thread:
    """Ask git in the background (two ``git`` processes, 30-40 ms) while the caller starts up."""
    thread = threading.Thread(target=git_sha, name="git-sha", daemon=True)
    thread.start()
    return thread


@functools.cache
def _git_sha() -> str | None:
    """The commit of the source tree (with ``-dirty`` when it has uncommitted changes), or None
    for an installed wheel: its packages sit in site-packages, which may well be inside some
    git work tree (a ``.venv`` in a checkout) whose commit says nothing about the installed
    code. Only a source checkout, the folder holding ``pyproject.toml``, is asked."""
    if not (_ROOT / "pyproject.toml").is_file():
        return None
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=_ROOT, capture_output=True, text=True, timeout=5
        )
        if sha.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=_ROOT,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return sha.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError) as exc:
        log.debug("no git sha: %s", exc)
        return None


@functools.cache
def version() -> str:
    try:
        return metadata.version("swarm-study")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def software_info() -> dict[str, Any]:
    return {
        "package": "swarm-study",
        "version": version(),
        "git_sha": git_sha(),
        "python": platform.python_version(),
    }
