"""kill -9 at random moments, and what each kill left.

    python tools/kill_trials.py console --trials 20 [--seed S] [--root DIR]
    python tools/kill_trials.py demo --trials 20 [--seed S]

``console``: a console process (offscreen, synthetic devices, runs free-running) resumes the
participant where it is, or registers the next one when the last is done, and walks the protocol
with the scripted experimenter; it is killed with SIGKILL after a random 0.5-12 s. After each
kill the trial checks what is on disk:

* every file that existed before the trial and is not a state file that is replaced atomically
  (``session.json``, ``ledger.csv``, the writer lock, a run's ``meta.json``) or a log that is
  appended (``samples.csv``, ``events.csv``) is byte-for-byte unchanged: nothing was overwritten;
* every JSON file parses (nothing half-written looks complete);
* the participant opens for writing again (the dead holder's lock is taken over) and recovers:
  the next trial resumes it at the interrupted step.

``demo``: ``swarm-study demo --participants 4`` into a fresh folder, killed after a random
1-20 s; the trial checks that no worker process outlives it by more than 5 s, that nothing is
written after that, that every JSON file parses, and that every participant it registered opens
and recovers (or is listed with its problem).

Prints one line per trial and a summary; exits 1 when any trial found a problem. The kill is
``Popen.kill()``: SIGKILL on POSIX, TerminateProcess on Windows (neither lets the process clean
up). ``console`` runs on every system; ``demo`` is Linux only, because it finds the demo's worker
processes in /proc (elsewhere it says so and exits 1).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

REPLACED = {"session.json", "ledger.csv", ".writer.lock", "meta.json"}
APPENDED = {"samples.csv", "events.csv"}


def _digest(root: Path) -> dict[str, str]:
    out = {}
    for f in sorted(root.rglob("*")):
        if f.is_file():
            out[str(f.relative_to(root))] = hashlib.sha256(f.read_bytes()).hexdigest()
    return out


def _bad_json(root: Path) -> list[str]:
    bad = []
    for f in root.rglob("*.json"):
        try:
            json.loads(f.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            bad.append(f"{f.relative_to(root)}: {exc}")
    return bad


def _overwritten(before: dict[str, str], after: dict[str, str]) -> list[str]:
    out = []
    for rel, digest in before.items():
        name = Path(rel).name
        if name in REPLACED or name in APPENDED:
            continue
        if rel not in after:
            out.append(f"{rel} disappeared")
        elif after[rel] != digest:
            out.append(f"{rel} changed")
    return out


def _reopen(root: Path) -> tuple[list[str], str]:
    """Open every participant for writing and recover; (problems, a state summary)."""
    from core.errors import SwarmStudyError
    from study.records.participants import ResultsRoot

    problems: list[str] = []
    states = []
    results = ResultsRoot(root)
    for entry in results.listing():
        pid = entry.pid
        if entry.problem:
            problems.append(f"{pid}: listed with a problem: {entry.problem}")
            continue
        try:
            p = results.open(pid)
            try:
                p.recover()
                step = p.next_step()
                states.append(f"{pid}@{step.id if step else 'done'}")
            finally:
                p.close()
        except SwarmStudyError as exc:
            problems.append(f"{pid}: {exc}")
    return problems, " ".join(states)


# ---- console ------------------------------------------------------------------------------------
def console_target(root: str) -> None:
    """The killed process: resume the newest unfinished participant, or register one."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtWidgets import QApplication

    from app.main_window import MainWindow
    from app.scripted import ScriptedSession
    from app.session import ConsoleSettings
    from devices.rig import DeviceConfig
    from study.records.participants import ResultsRoot

    app = QApplication(sys.argv[:1])
    window = MainWindow(
        ConsoleSettings(root=Path(root), fpv_mirror=False),
        DeviceConfig(mode="synthetic", free_running=True, time_scale=10.0),
    )
    window.show()
    script = ScriptedSession(window, seed=int(time.time()))
    while True:
        pending = [
            e.pid
            for e in ResultsRoot(root).listing()
            if not e.problem and e.participant is not None and not e.participant.done
        ]
        if pending:
            script.resume(pending[-1])
        else:
            script.register()
        script.run_to_end()
        window.show_start()
    del app


def console_trials(n: int, rng: random.Random, root: Path) -> list[str]:
    lines = []
    failures = 0
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen", PYTHONUNBUFFERED="1")
    for i in range(n):
        before = _digest(root) if root.exists() else {}
        delay = rng.uniform(0.5, 12.0)
        proc = subprocess.Popen(
            [sys.executable, __file__, "console-target", str(root)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
            cwd=ROOT,
        )
        time.sleep(delay)
        proc.kill()
        proc.wait(30)
        after = _digest(root) if root.exists() else {}
        problems = _overwritten(before, after) + _bad_json(root) if root.exists() else []
        reopen_problems, state = _reopen(root) if root.exists() else ([], "")
        problems += reopen_problems
        failures += bool(problems)
        runs = sum(1 for r in after if r.endswith("meta.json"))
        line = (
            f"console trial {i + 1:2d}: killed after {delay:4.1f} s; {runs} run folder(s) on "
            f"disk; resumes at {state or '-'}; "
            + ("ok" if not problems else "PROBLEMS: " + "; ".join(problems))
        )
        print(line, flush=True)
        lines.append(line)
    lines.append(f"console: {n - failures} of {n} trials left nothing overwritten or unreadable")
    return lines


# ---- demo ---------------------------------------------------------------------------------------
LINUX_ONLY = "kill_trials demo: Linux only (it finds the demo's workers in /proc)"


def _proc() -> Path:
    """/proc, where the demo's workers are found (Linux only: elsewhere exit with the reason)."""
    if not sys.platform.startswith("linux"):
        raise SystemExit(LINUX_ONLY)
    return Path("/proc")


def _children(pid: int) -> set[int]:
    out = set()
    for stat in _proc().glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def _alive(pids: set[int]) -> set[int]:
    alive = set()
    for pid in pids:
        try:
            state = (_proc() / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(pid)
    return alive


def demo_trials(n: int, rng: random.Random) -> list[str]:
    if not sys.platform.startswith("linux"):
        raise SystemExit(LINUX_ONLY)
    lines = []
    failures = 0
    exe = Path(sys.executable).with_name("swarm-study")
    for i in range(n):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "demo"
            delay = rng.uniform(1.0, 20.0)
            proc = subprocess.Popen(
                [str(exe), "demo", "--participants", "4", "--workers", "2", "--out", str(out)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            deadline = time.monotonic() + delay
            children: set[int] = set()
            while time.monotonic() < deadline and proc.poll() is None:
                children |= _children(proc.pid)
                time.sleep(0.05)
            finished = proc.poll() is not None
            proc.kill()
            proc.wait(30)
            t_kill = time.monotonic()
            while _alive(children) and time.monotonic() - t_kill < 5.0:
                time.sleep(0.1)
            survivors = _alive(children)
            for pid in survivors:
                os.kill(pid, signal.SIGKILL)
            root = out / "participants"
            problems = [f"worker {pid} outlived the demo by 5 s" for pid in sorted(survivors)]
            if root.exists():
                first = _digest(root)
                time.sleep(1.0)
                if _digest(root) != first:
                    problems.append("files still changed after the kill")
                problems += _bad_json(root)
                reopen_problems, state = _reopen(root)
                problems += reopen_problems
            else:
                state = "no participant registered yet"
            failures += bool(problems)
            line = (
                f"demo trial {i + 1:2d}: killed after {delay:4.1f} s"
                f"{' (had finished)' if finished else ''}, {len(children)} worker(s); "
                f"{state}; " + ("ok" if not problems else "PROBLEMS: " + "; ".join(problems))
            )
            print(line, flush=True)
            lines.append(line)
    lines.append(f"demo: {n - failures} of {n} trials left no worker, nothing unreadable")
    return lines


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "console-target":
        console_target(argv[1])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["console", "demo"])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--root", type=Path, help="console: the results root (default: a temp dir)")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    if args.what == "console":
        root = args.root or Path(tempfile.mkdtemp(prefix="kill-trials-")) / "participants"
        lines = console_trials(args.trials, rng, root)
    else:
        lines = demo_trials(args.trials, rng)
    print(lines[-1])
    return 0 if all("PROBLEMS" not in line for line in lines) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
