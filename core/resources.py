"""Data shipped inside the packages (the courses, the consent text), found through
:mod:`importlib.resources` so that a wheel or ``pip install .`` finds them as well as a checkout.

The files used to sit in folders beside the packages and were found through
``Path(__file__).parent.parent``; that works only in an editable checkout, because an installed
wheel holds the packages and nothing beside them. Now each data folder lives in the package that
reads it and is listed as package data in ``pyproject.toml``.

Callers want a real folder (they glob it, hash its files, show its paths to the experimenter), so
:func:`shipped_dir` returns a :class:`~pathlib.Path`. For an ordinary install (a wheel unpacked
into site-packages, an editable checkout) that is the folder itself; for a package imported from
a zip archive the folder is copied once into a temporary folder that is removed at exit.
"""

from __future__ import annotations

import atexit
import functools
import logging
import shutil
import tempfile
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from core.errors import ConfigError

log = logging.getLogger(__name__)


@functools.cache
def shipped_dir(package: str, name: str = "") -> Path:
    """The folder ``name`` shipped inside ``package`` (``shipped_dir("study.records", "consent")``),
    or the package's own folder when ``name`` is empty (``shipped_dir("courses")``).

    The modules call this at import, so an install that lost its package data does not fail
    there, with a traceback before any command can report it: the folder's path is returned
    anyway, a warning is logged, and the first read of a file in it fails naming the path.
    Raises :class:`~core.errors.ConfigError` when ``package`` is not importable, or when it is
    imported from an archive that lacks the folder."""
    try:
        root = resources.files(package)
    except ModuleNotFoundError as exc:
        raise ConfigError(f"{package}/{name}", f"package {package!r} not found") from exc
    node = root / name if name else root
    if isinstance(node, Path):
        if not node.is_dir():
            log.warning("%s: the data folder is not installed (check package-data)", node)
        return node
    if not node.is_dir():
        raise ConfigError(
            f"{package}/{name}",
            f"the data folder is not installed with package {package!r} (check package-data)",
        )
    tmp = Path(tempfile.mkdtemp(prefix=f"swarm-study-{package}-{name}-"))
    atexit.register(shutil.rmtree, tmp, True)
    _copy_tree(node, tmp)
    log.debug("%s/%s is not a folder on disk (zip import); copied to %s", package, name, tmp)
    return tmp


def _copy_tree(node: Traversable, dest: Path) -> None:
    dest.mkdir(parents=True, exist_ok=True)
    for child in node.iterdir():
        if child.is_dir():
            _copy_tree(child, dest / child.name)
        else:
            (dest / child.name).write_bytes(child.read_bytes())
