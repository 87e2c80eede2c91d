"""Child programs that end with everything they started: one process group per child.

A helper program (LabRecorderCLI, say) may start programs of its own, and one of those can
hold the helper's output pipe open after the helper is gone: a reader of that pipe then waits
for an end that never comes, and the grandchild keeps running. So a child is started in a group
of its own (:func:`group_options`) and ended with the whole group (:func:`kill_group`):

* POSIX: ``start_new_session=True`` makes the child the leader of a new session and process
  group whose id is its pid; ``killpg`` sends SIGKILL to every member, also after the leader
  has exited (the group lives on while a member does, and its id is not given to a new
  process meanwhile).
* Windows: ``CREATE_NEW_PROCESS_GROUP`` (a console Ctrl+C to the console does not reach the
  child), and ``taskkill /F /T`` ends the child's tree while the child runs; the child itself
  is then terminated whatever taskkill did. Once the child has exited, Windows no longer links
  its children to it, so a grandchild that outlives a child which exited by itself is not
  found there.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
from typing import Any

log = logging.getLogger(__name__)

TASKKILL_TIMEOUT_S = 10.0


def group_options() -> dict[str, Any]:
    """``subprocess.Popen`` keyword arguments that start the child in a group of its own."""
    if sys.platform == "win32":
        return {"creationflags": subprocess.CREATE_NEW_PROCESS_GROUP}
    return {"start_new_session": True}


def kill_group(proc: subprocess.Popen[Any]) -> None:
    """Kill ``proc`` and every process of its group (module docstring); never raises for a
    group that has already ended. Does not wait: call ``proc.wait`` after it."""
    if sys.platform == "win32":
        if proc.poll() is None:
            try:
                subprocess.run(
                    ["taskkill", "/F", "/T", "/PID", str(proc.pid)],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    timeout=TASKKILL_TIMEOUT_S,
                    check=False,
                )
            except (OSError, subprocess.SubprocessError) as exc:
                log.warning("taskkill of process %d failed: %s", proc.pid, exc)
        with contextlib.suppress(OSError):
            if proc.poll() is None:
                proc.kill()
        return
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass  # the whole group has ended
    except PermissionError:
        # Not our group (the child could not start one): end the child at least.
        with contextlib.suppress(OSError):
            if proc.poll() is None:
                proc.kill()
