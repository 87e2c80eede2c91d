"""A wheel of this checkout, installed into a fresh virtual environment, runs from another folder
(issue 12): ``swarm-study course check course1`` and a 2-participant ``swarm-study demo``.

This is the test that an editable checkout cannot pass by accident. The shipped courses and the
consent text used to be found through ``Path(__file__).parent.parent``, which only works when the
packages sit in the checkout; a wheel has nothing beside its packages. So the wheel is built from
a copy of the packages, ``pyproject.toml`` and the README (what a wheel is made of), installed
into a new venv with ``--no-deps``, and that venv gets the third-party dependencies without a
network through a ``.pth`` line naming this interpreter's site-packages, *after* its own. Only
plain path lines are added that way: the editable install's ``.pth`` hook in those
site-packages is not run, so its finder is not installed, and the checkout is never on
``sys.path``. The first test asserts exactly that, so that the other two cannot pass on the
checkout's files.

The build uses this environment's setuptools (``--no-build-isolation``: no network), which must
have ``bdist_wheel`` (setuptools >= 70.1, in the ``test`` extra).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
PIP = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
# A subprocess of the fresh venv sees none of the caller's Python path settings.
DROP_ENV = ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "PYTHONUSERBASE", "VIRTUAL_ENV")


@dataclass(frozen=True)
class Installed:
    venv: Path
    python: Path
    script: Path
    site: Path
    elsewhere: Path  # an empty folder outside the checkout and the venv: the working directory
    env: dict[str, str]

    def run(self, *args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            list(args),
            cwd=self.elsewhere,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )


def _package_dirs() -> list[str]:
    """The top-level package folders, from ``pyproject.toml``'s ``packages.find.include``."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    include = config["tool"]["setuptools"]["packages"]["find"]["include"]
    return sorted({pattern.rstrip("*").rstrip(".") for pattern in include})


def _dependency_dirs() -> list[str]:
    """Where this interpreter's third-party packages are: its site-packages folders only (never
    the checkout, which pytest may have put on ``sys.path``)."""
    found = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    found += [p for p in sys.path if Path(p).name in ("site-packages", "dist-packages")]
    out: list[str] = []
    for p in found:
        rp = str(Path(p).resolve())
        if Path(rp).is_dir() and rp not in out and Path(rp) != ROOT:
            out.append(rp)
    return out


def _check(proc: subprocess.CompletedProcess[str], what: str) -> str:
    assert proc.returncode == 0, f"{what} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    try:
        st = metadata.version("setuptools")
    except metadata.PackageNotFoundError:
        st = "0"
    assert tuple(int(x) for x in st.split(".")[:2]) >= (70, 1), (
        f"setuptools {st} has no bdist_wheel: `make install` (the test extra) brings >= 70.1"
    )
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in _package_dirs():
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    dist = tmp / "dist"
    cmd = [*PIP, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q"]
    _check(subprocess.run([*cmd, "-w", str(dist), str(src)], capture_output=True, text=True,
                          timeout=300, check=False), "pip wheel")  # fmt: skip
    (wheel,) = dist.glob("swarm_study-*.whl")

    venv = tmp / "venv"
    _check(subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)],
                          capture_output=True, text=True, timeout=120, check=False), "venv")  # fmt: skip
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    exe = ".exe" if os.name == "nt" else ""
    python = bindir / f"python{exe}"
    env = {k: v for k, v in os.environ.items() if k not in DROP_ENV}
    env.update(PYTHONNOUSERSITE="1", PYTHONSAFEPATH="1", QT_QPA_PLATFORM="offscreen")
    site = Path(
        _check(
            subprocess.run(
                [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                capture_output=True, text=True, env=env, timeout=60, check=False,
            ),
            "fresh python",
        ).strip()
    )  # fmt: skip
    cmd = [*PIP, "--python", str(python), "install", "--no-deps", "--no-index", "-q"]
    _check(subprocess.run([*cmd, "--no-warn-script-location", str(wheel)], capture_output=True,
                          text=True, timeout=300, check=False), "pip install")  # fmt: skip
    # After the venv's own site-packages (a .pth line is appended to sys.path): dependencies only.
    (site / "zz_dev_dependencies.pth").write_text(
        "".join(f"{d}\n" for d in _dependency_dirs()), encoding="utf-8"
    )
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return Installed(venv, python, bindir / f"swarm-study{exe}", site, elsewhere, env)


PROBE = """
import json, sys
import app, core, sim, study
from importlib import metadata
from study.records.consent import load_consent
from sim.render import SHADER_PROGRAMS, program_sources
c = load_consent()
print(json.dumps({
    "shaders": {p: program_sources(p) for p in SHADER_PROGRAMS},
    "files": [m.__file__ for m in (app, core, sim, study)],
    "path": sys.path,
    "finders": [repr(f) for f in sys.meta_path],
    "version": metadata.version("swarm-study"),
    "consent": str(c.path), "consent_sha256": c.sha256,
}))
"""


def test_the_fresh_venv_imports_the_wheel_not_the_checkout(installed: Installed) -> None:
    out = json.loads(_check(installed.run(str(installed.python), "-c", PROBE), "probe"))
    for f in out["files"]:
        assert Path(f).resolve().is_relative_to(installed.site.resolve()), f
    root = str(ROOT)
    assert not [p for p in out["path"] if p in (root, "") or Path(p or ".").resolve() == ROOT]
    assert not [f for f in out["finders"] if "editable" in f.lower()], out["finders"]
    assert out["version"] == metadata.version("swarm-study")
    consent = Path(out["consent"])
    assert consent.resolve().is_relative_to(installed.site.resolve())
    shipped = (ROOT / "study" / "records" / "consent" / consent.name).read_text(encoding="utf-8")
    assert out["consent_sha256"] == hashlib.sha256(shipped.encode("utf-8")).hexdigest()
    # The FPV's GLSL shaders are package data: the installed renderer reads the checkout's text.
    from sim.render import SHADER_PROGRAMS, program_sources

    assert out["shaders"] == {p: list(program_sources(p)) for p in SHADER_PROGRAMS}


def test_course_check_from_another_folder(installed: Installed) -> None:
    out = _check(installed.run(str(installed.script), "course", "check", "course1"), "check")
    summary = json.loads(out)
    assert summary["id"] == "course1" and summary["gates"] == 7
    assert Path(summary["file"]).resolve().is_relative_to(installed.site.resolve())
    raw = (ROOT / "courses" / "course1.toml").read_bytes()
    assert summary["sha256"] == hashlib.sha256(raw).hexdigest()


def test_two_participant_demo_from_another_folder(installed: Installed) -> None:
    help_text = _check(installed.run(str(installed.script), "demo", "--help"), "demo --help")
    assert "--participants" in help_text
    out = installed.elsewhere / "demo"
    args = ("demo", "--participants", "2", "--workers", "2", "--seed", "1", "--out", "demo", "-q")
    _check(installed.run(str(installed.script), *args, timeout=600), "demo")
    root = out / "participants"
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == ["P01", "P02"]
    metas = sorted(root.glob("P0*/runs/*/meta.json"))
    assert len(metas) == 16  # per participant: 2 blocks x (free practice, practice, run 1, run 2)
    for m in metas:
        meta = json.loads(m.read_text(encoding="utf-8"))
        course_file = Path(meta["course_file"])
        assert course_file.resolve().is_relative_to(installed.site.resolve()), course_file
        raw = (ROOT / "courses" / course_file.name).read_bytes()
        assert meta["course_sha256"] == hashlib.sha256(raw).hexdigest()
    # The analysis ran too: one row per participant and interface, and the report.
    with (out / "report" / "participants.csv").open(encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted((r["participant"], r["interface"]) for r in rows) == [
        ("P01", "body"), ("P01", "transmitter"), ("P02", "body"), ("P02", "transmitter")
    ]  # fmt: skip
    assert (out / "report" / "report.md").stat().st_size > 0
