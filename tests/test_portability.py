"""No POSIX-only (or Windows-only) call outside code that checks the platform (issue 12).

There is no Windows machine here, so what would break there is found statically: every module of
the project (the packages, tools/, benchmarks/, tests/) is parsed with :mod:`ast`, and each use of
an API that one of the systems lacks is an offence unless it sits in code guarded by a platform
check. The APIs:

* modules that do not exist on Windows (``pty``, ``fcntl``, ``termios``, ``tty``, ``resource``,
  ``pwd``, ``grp``, ...) or only there (``msvcrt``, ``winreg``, ...);
* ``os`` functions and flags missing on Windows (``fork``, ``setsid``, ``killpg``, ``getuid``,
  ``openpty``, ``fdatasync``, ``set_blocking`` before 3.12, ``O_DIRECTORY``, ``O_NONBLOCK``...),
  and ``os.kill`` (Windows terminates the process whatever the signal);
* signals and signal calls missing on Windows (``SIGKILL``, ``SIGHUP``, ``alarm``,
  ``pthread_kill``...), ``select.select``/``poll`` (Windows selects sockets only),
  ``ctypes.CDLL``/``find_library`` (a libc), ``"/proc"`` and ``libc.so`` paths;
* ``subprocess`` arguments Windows refuses (``preexec_fn``, ``pass_fds``, ``user``, ...), and the
  ``fork`` start method of multiprocessing;
* ``os.fsync`` of a descriptor that is open for reading only: a directory (``os.open(dir,
  O_RDONLY)``) or a file opened ``"rb"``: Windows refuses both (EBADF), which would make every
  durable write fail there.

A use is guarded when it sits in a branch of an ``if``/``while``/conditional expression or after
a short-circuiting ``and``/``or`` operand that tests the platform (``sys.platform``, ``os.name``,
``platform.system()``, ``hasattr(...)``, a name like ``IS_LINUX``, a comparison with ``"fork"``,
the start method only POSIX has), after an ``if <platform
test>:`` whose body returns or raises (an early exit), in the body of a ``try`` that catches
``ImportError`` or ``AttributeError``, in a function or module marked
``pytest.mark.skipif(<platform test>)``. Files that are POSIX tools on purpose are on
:data:`ALLOWED` with the reason; an entry that no longer offends fails too, so the list stays
true. The checker itself is tested on small snippets first.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("core", "sim", "devices", "study", "widgets", "app", "tools", "benchmarks", "tests")

POSIX_MODULES = {
    "pty", "fcntl", "termios", "tty", "resource", "pwd", "grp", "spwd", "crypt", "posix",
    "syslog", "readline", "curses", "nis", "ossaudiodev",
}  # fmt: skip
WINDOWS_MODULES = {"msvcrt", "winreg", "_winreg", "_winapi", "winsound", "nt"}
_POSIX_OS = """fork forkpty setsid getsid setpgrp setpgid getpgid getpgrp killpg getuid geteuid
getgid getegid getgroups setuid seteuid setgid setegid setgroups initgroups chown lchown fchown
openpty ttyname ctermid sync fdatasync mkfifo mknod major minor makedev nice getloadavg uname
statvfs fstatvfs sysconf sysconf_names pathconf fpathconf confstr wait3 wait4 WNOHANG WUNTRACED
WIFSIGNALED WIFEXITED WEXITSTATUS WTERMSIG WIFSTOPPED WSTOPSIG sched_getaffinity
sched_setaffinity sched_yield posix_fadvise posix_fallocate pipe2 set_blocking get_blocking
register_at_fork getpriority setpriority pread pwrite sendfile memfd_create eventfd pidfd_open
O_DIRECTORY O_NOFOLLOW O_NONBLOCK O_NDELAY O_CLOEXEC O_SYNC O_DSYNC O_RSYNC O_NOCTTY O_ASYNC
O_NOATIME O_PATH O_TMPFILE O_EXLOCK O_SHLOCK O_LARGEFILE O_DIRECT kill"""
_POSIX_SIGNAL = """SIGKILL SIGHUP SIGQUIT SIGUSR1 SIGUSR2 SIGALRM SIGCHLD SIGPIPE SIGSTOP SIGCONT
SIGTSTP SIGTTIN SIGTTOU SIGWINCH SIGXCPU SIGXFSZ SIGVTALRM SIGPROF SIGIO SIGPOLL SIGPWR SIGSYS
SIGURG SIGTRAP SIGBUS SIGRTMIN SIGRTMAX alarm pause setitimer getitimer siginterrupt sigwait
sigwaitinfo sigtimedwait sigpending pthread_kill pthread_sigmask pidfd_send_signal ITIMER_REAL
ITIMER_VIRTUAL ITIMER_PROF SIG_BLOCK SIG_UNBLOCK SIG_SETMASK"""
FORBIDDEN = (
    {f"os.{a}" for a in _POSIX_OS.split()}
    | {f"signal.{a}" for a in _POSIX_SIGNAL.split()}
    | {"signal.CTRL_C_EVENT", "signal.CTRL_BREAK_EVENT", "signal.SIGBREAK"}
    | {"select.select", "select.poll", "select.epoll", "select.kqueue", "select.devpoll"}
    | {"ctypes.CDLL", "ctypes.cdll", "ctypes.util.find_library", "ctypes.PyDLL", "ctypes.pydll"}
    | {"ctypes.WinDLL", "ctypes.windll", "ctypes.OleDLL", "ctypes.oledll", "ctypes.WinError"}
    | {"ctypes.get_last_error", "ctypes.set_last_error", "ctypes.FormatError", "time.tzset"}
    | {"socket.AF_UNIX"}
    | {"shutil.chown", "os.path.samestat", "multiprocessing.reduction.sendfds"}
)
POPEN_ONLY_POSIX = {"preexec_fn", "pass_fds", "process_group", "user", "group", "extra_groups",
                    "umask", "restore_signals"}  # fmt: skip
SUBPROCESS_CALLS = {"Popen", "run", "call", "check_call", "check_output"}
PLATFORM_NAME = re.compile(r"(?i)^_?(is|on)?_?(windows|win32|linux|posix|darwin|macos|nt)$")
GUARD_EXCEPTIONS = {"ImportError", "ModuleNotFoundError", "AttributeError"}

# Files that are POSIX-only on purpose, with the reason; each must still offend.
ALLOWED: dict[str, str] = {
    "devices/imu/emulator.py": (
        "the LPMS-B2 emulator serves the sensor on a pseudo-terminal (pty, tty, select on a "
        "file descriptor, os.set_blocking): a POSIX development tool, never imported by the "
        "console. The module imports on Windows (tty is imported inside PtyEmulator); only "
        "the emulator itself needs a POSIX system"
    ),
    "benchmarks/bench_memory.py": (
        "rss_mb() reads /proc/self/statm with os.sysconf; it is called only after main()'s "
        "Linux check (a check in another function than the one guarded)"
    ),
    "study/analysis/report.py": (
        "_draw_parallel uses the fork start method; its one caller calls it only when "
        "mp_start_method() == 'fork' (a check in another function). Asked of its owner: the "
        "same check at the top of _draw_parallel, then this entry goes"
    ),
    # Crash tests: a process killed with SIGKILL and its returncode -SIGKILL. Needed from their
    # owners: proc.kill() (TerminateProcess on Windows), returncode != 0, or a skipif on win32.
    "tests/gui/test_gui_session.py": "kill -9 of a console mid-run (send_signal(SIGKILL))",
    "tests/study/test_study_lock.py": "kill -9 of a lock holder (os.kill(pid, SIGKILL))",
    "tests/study/test_study_metrics.py": "kill -9 of a run writer (os.kill(pid, SIGKILL))",
    "tests/study/test_study_records.py": "kill -9 of a records writer (os.kill(pid, SIGKILL))",
}
SELF = "tests/test_portability.py"  # its snippets offend on purpose


@dataclass(frozen=True)
class Offence:
    path: str
    line: int
    what: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.what}"


def _dotted(node: ast.expr, aliases: dict[str, str]) -> str | None:
    """``os.O_RDONLY`` -> "os.O_RDONLY", with import aliases resolved (``import os as o``)."""
    if isinstance(node, ast.Name):
        return aliases.get(node.id)
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value, aliases)
        return f"{base}.{node.attr}" if base else None
    return None


def _is_platform_test(node: ast.AST, aliases: dict[str, str]) -> bool:
    for sub in ast.walk(node):
        name = _dotted(sub, aliases) if isinstance(sub, ast.expr) else None
        if name in ("sys.platform", "os.name", "platform.system", "platform.platform"):
            return True
        if isinstance(sub, ast.Call) and getattr(sub.func, "id", None) == "hasattr":
            return True
        if isinstance(sub, ast.Compare):  # start_method() == "fork": fork exists only on POSIX
            sides = [sub.left, *sub.comparators]
            if any(isinstance(c, ast.Constant) and c.value == "fork" for c in sides):
                return True
        if isinstance(sub, ast.Name) and PLATFORM_NAME.search(sub.id):
            return True
        if isinstance(sub, ast.Attribute) and PLATFORM_NAME.search(sub.attr):
            return True
    return False


def _exits(body: list[ast.stmt]) -> bool:
    """The block ends in return, raise, continue or a call that does not come back."""
    if not body:
        return False
    last = body[-1]
    if isinstance(last, (ast.Return, ast.Raise, ast.Continue, ast.Break)):
        return True
    if isinstance(last, ast.Expr) and isinstance(last.value, ast.Call):
        f = last.value.func
        name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
        return name in ("exit", "_exit", "skip", "fail", "abort")
    return False


def _catches_guard(handler: ast.ExceptHandler) -> bool:
    t = handler.type
    names = t.elts if isinstance(t, ast.Tuple) else [t] if t is not None else []
    return any(getattr(n, "id", getattr(n, "attr", None)) in GUARD_EXCEPTIONS for n in names)


def _open_mode(call: ast.Call, aliases: dict[str, str]) -> str | None:
    """'ro'/'rw' for ``open(...)``/``X.open(...)``/``os.open(...)`` calls, else None."""
    func = _dotted(call.func, aliases)
    if func == "os.open":
        flags = call.args[1] if len(call.args) > 1 else None
        names = {_dotted(n, aliases) for n in ast.walk(flags)} if flags is not None else set()
        return "rw" if names & {"os.O_WRONLY", "os.O_RDWR"} else "ro"
    is_open = (isinstance(call.func, ast.Name) and call.func.id == "open") or (
        isinstance(call.func, ast.Attribute) and call.func.attr == "open" and func is None
    )
    if not is_open:
        return None
    args = call.args if isinstance(call.func, ast.Name) else [ast.Constant(None), *call.args]
    mode: ast.expr | None = args[1] if len(args) > 1 else None
    for kw in call.keywords:
        if kw.arg == "mode":
            mode = kw.value
    if mode is None:
        return "ro"
    if isinstance(mode, ast.Constant) and isinstance(mode.value, str):
        return "rw" if set(mode.value) & set("wax+") else "ro"
    return None  # a computed mode: unknown


class Checker:
    def __init__(self, path: str, tree: ast.Module) -> None:
        self.path = path
        self.tree = tree
        self.aliases: dict[str, str] = {}
        self.offences: list[Offence] = []
        self._docstrings: set[int] = set()
        scopes = (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
        for n in ast.walk(tree):  # aliases first: a guard may use a name imported below it
            if isinstance(n, scopes) and n.body and isinstance(n.body[0], ast.Expr):
                if isinstance(n.body[0].value, ast.Constant):
                    self._docstrings.add(id(n.body[0].value))
            elif isinstance(n, ast.Import):
                for al in n.names:
                    top = al.name.split(".")[0]
                    self.aliases[al.asname or top] = al.name if al.asname else top
            elif isinstance(n, ast.ImportFrom) and n.module and not n.level:
                for al in n.names:
                    self.aliases[al.asname or al.name] = f"{n.module}.{al.name}"

    def run(self) -> list[Offence]:
        guarded = any(
            isinstance(st, ast.Assign)
            and any(getattr(t, "id", None) == "pytestmark" for t in st.targets)
            and _is_platform_test(st.value, self.aliases)
            for st in self.tree.body
        )
        self.body(self.tree.body, guarded, scope={})
        return self.offences

    def flag(self, node: ast.AST, what: str) -> None:
        self.offences.append(Offence(self.path, getattr(node, "lineno", 0), what))

    def body(self, stmts: Iterable[ast.stmt], guarded: bool, scope: dict[str, str]) -> None:
        for st in stmts:
            self.node(st, guarded, scope)
            early_exit = isinstance(st, ast.If) and (_exits(st.body) or _exits(st.orelse))
            if early_exit and _is_platform_test(st.test, self.aliases):
                guarded = True  # the rest of the block runs only on the systems that passed

    def node(self, node: ast.AST, guarded: bool, scope: dict[str, str]) -> None:
        a = self.aliases
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            marked = any(_is_platform_test(d, a) for d in node.decorator_list)
            for d in node.decorator_list:
                self.node(d, guarded, scope)
            self.body(node.body, guarded or marked, scope={})  # a new scope of descriptors
            return
        if isinstance(node, (ast.If, ast.While)) and _is_platform_test(node.test, a):
            self.node(node.test, guarded, scope)
            self.body(node.body, True, scope)
            self.body(node.orelse, True, scope)
            return
        if isinstance(node, ast.IfExp) and _is_platform_test(node.test, a):
            self.node(node.test, guarded, scope)
            self.node(node.body, True, scope)
            self.node(node.orelse, True, scope)
            return
        if isinstance(node, ast.BoolOp):
            for v in node.values:
                self.node(v, guarded, scope)
                guarded = guarded or _is_platform_test(v, a)
            return
        if isinstance(node, ast.Try):
            caught = any(_catches_guard(h) for h in node.handlers)
            self.body(node.body, guarded or caught, scope)
            for h in node.handlers:
                self.body(h.body, guarded, scope)
            self.body(node.orelse, guarded, scope)
            self.body(node.finalbody, guarded, scope)
            return
        if not guarded:
            self.offence(node, scope)
        self.bind(node, scope)
        for field, value in ast.iter_fields(node):
            if isinstance(value, list) and value and isinstance(value[0], ast.stmt):
                self.body(value, guarded, scope)
            elif isinstance(value, list):
                for v in value:
                    if isinstance(v, ast.AST):
                        self.node(v, guarded, scope)
            elif isinstance(value, ast.AST) and field != "ctx":
                self.node(value, guarded, scope)

    def bind(self, node: ast.AST, scope: dict[str, str]) -> None:
        """Remember which names hold descriptors opened read-only (for the fsync rule)."""
        pairs: list[tuple[ast.expr, ast.expr]] = []
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            pairs.append((node.targets[0], node.value))
        elif isinstance(node, ast.With):
            pairs += [(i.optional_vars, i.context_expr) for i in node.items if i.optional_vars]
        for target, value in pairs:
            if isinstance(target, ast.Name) and isinstance(value, ast.Call):
                mode = _open_mode(value, self.aliases)
                if mode is not None:
                    scope[target.id] = mode
                else:
                    scope.pop(target.id, None)

    def offence(self, node: ast.AST, scope: dict[str, str]) -> None:
        a = self.aliases
        if isinstance(node, ast.Import):
            for al in node.names:
                top = al.name.split(".")[0]
                if top in POSIX_MODULES | WINDOWS_MODULES:
                    self.flag(node, f"import {al.name}")
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            top = node.module.split(".")[0]
            if top in POSIX_MODULES | WINDOWS_MODULES:
                self.flag(node, f"from {node.module} import ...")
            for al in node.names:
                if f"{node.module}.{al.name}" in FORBIDDEN:
                    self.flag(node, f"from {node.module} import {al.name}")
        elif isinstance(node, (ast.Attribute, ast.Name)) and isinstance(node.ctx, ast.Load):
            name = _dotted(node, a)
            if name in FORBIDDEN and not (isinstance(node, ast.Name) and "." in name):
                self.flag(node, name)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if id(node) not in self._docstrings:
                v = node.value
                if v == "/proc" or v.startswith("/proc/") or "libc.so" in v:
                    self.flag(node, f"path {v!r}")
        elif isinstance(node, ast.Call):
            func = _dotted(node.func, a) or ""
            tail = func.rsplit(".", 1)[-1] if func else getattr(node.func, "attr", "")
            if func.startswith("subprocess.") and tail in SUBPROCESS_CALLS:
                for kw in node.keywords:
                    if kw.arg in POPEN_ONLY_POSIX:
                        self.flag(node, f"{func}({kw.arg}=...)")
            if tail in ("get_context", "set_start_method") and node.args:
                m = node.args[0]
                if isinstance(m, ast.Constant) and m.value in ("fork", "forkserver"):
                    self.flag(node, f"multiprocessing start method {m.value!r}")
            if func == "os.fsync" and node.args:
                fd = node.args[0]
                if isinstance(fd, ast.Call) and isinstance(fd.func, ast.Attribute):
                    fd = fd.func.value  # f.fileno()
                if isinstance(fd, ast.Name) and scope.get(fd.id) == "ro":
                    self.flag(node, f"os.fsync of {fd.id}, open for reading only")


def check_source(source: str, path: str = "<snippet>") -> list[Offence]:
    return Checker(path, ast.parse(source)).run()


def _project_files() -> Iterator[Path]:
    for top in SCANNED:
        for p in sorted((ROOT / top).rglob("*.py")):
            if "__pycache__" not in p.parts:
                yield p


# ---- the checker on snippets ---------------------------------------------------------------
OFFENDING = {
    "import fcntl": "import fcntl",
    "import os\nos.fork()": "os.fork",
    "import os as o\no.killpg(1, 9)": "os.killpg",
    "from os import setsid": "from os import setsid",
    "import os, signal\nos.kill(1, signal.SIGTERM)": "os.kill",
    "import signal\np.send_signal(signal.SIGKILL)": "signal.SIGKILL",
    "import os\nfd = os.open('d', os.O_RDONLY)\nos.fsync(fd)": "os.fsync of fd",
    "import os\nwith open('f', 'rb') as f:\n    os.fsync(f.fileno())": "os.fsync of f",
    "import os\nfd = os.open('d', os.O_RDONLY | os.O_DIRECTORY)": "os.O_DIRECTORY",
    "import ctypes\nctypes.CDLL('libc.so.6')": "ctypes.CDLL",
    "import subprocess\nsubprocess.Popen(['x'], preexec_fn=f)": "preexec_fn",
    "import multiprocessing as mp\nmp.get_context('fork')": "start method 'fork'",
    "from pathlib import Path\nPath('/proc').glob('*')": "path '/proc'",
    "import msvcrt": "import msvcrt",
    "import sys\ndef f():\n    if sys.platform == 'win32':\n        pass\n    import pty": "import pty",
    "try:\n    import fcntl\nexcept OSError:\n    pass": "import fcntl",
}
CLEAN = [
    "import sys\nif sys.platform == 'win32':\n    import msvcrt\nelse:\n    import fcntl",
    "import os\nif os.name != 'nt':\n    os.setsid()",
    "import os\nuser = os.getuid() if hasattr(os, 'getuid') else 0",
    "try:\n    import termios\nexcept ImportError:\n    termios = None",
    "import sys, signal\ndef f():\n    if not sys.platform.startswith('linux'):\n"
    "        return False\n    return signal.SIGKILL",
    "import os\nfd = os.open('f', os.O_RDWR | os.O_CREAT)\nos.fsync(fd)",
    "import os\nwith open('f', 'r+b') as f:\n    os.fsync(f.fileno())",
    "import sys, os\nok = sys.platform == 'linux' and os.getuid() == 0",
    "import pytest, sys, signal\n@pytest.mark.skipif(sys.platform == 'win32', reason='x')\n"
    "def test_x():\n    signal.SIGKILL",
    "import pytest, sys, os\npytestmark = pytest.mark.skipif(os.name == 'nt', reason='x')\n"
    "os.kill(1, 9)",
    "import os\nflags = os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_TRUNC | os.O_APPEND",
    "import multiprocessing as mp\ndef f():\n    if method() != 'fork':\n        return None\n"
    "    return mp.get_context('fork')",
    "import signal\nsignal.signal(signal.SIGTERM, h)\nsignal.signal(signal.SIGINT, h)",
    'def f():\n    """Reads /proc on Linux."""',
]


@pytest.mark.parametrize(("source", "what"), OFFENDING.items())
def test_the_checker_finds(source: str, what: str) -> None:
    found = check_source(source)
    assert any(what in o.what for o in found), (source, found)


@pytest.mark.parametrize("source", CLEAN)
def test_the_checker_accepts_guarded_code(source: str) -> None:
    assert check_source(source) == []


# ---- the project ---------------------------------------------------------------------------
def test_no_platform_only_call_outside_a_platform_check() -> None:
    offences: list[Offence] = []
    allowed_hit: set[str] = set()
    for p in _project_files():
        rel = p.relative_to(ROOT).as_posix()
        if rel == SELF:
            continue
        found = check_source(p.read_text(encoding="utf-8"), rel)
        if rel in ALLOWED:
            allowed_hit.update([rel] if found else [])
        else:
            offences += found
    assert not offences, "platform-only code outside a platform check:\n" + "\n".join(
        map(str, offences)
    )
    assert allowed_hit == set(ALLOWED), f"no longer offending: {set(ALLOWED) - allowed_hit}"
