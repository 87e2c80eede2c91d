"""The consent text: versioned files ``consent_v<N>.md`` (the version is the file name).

A lab adds its ethics-approved text as a new version file; every consent record stores the
version and the sha256 of the exact text shown (``study.records.participants.Participant.submit_consent``),
so earlier records keep pointing at the text their participants read.

The shipped text is package data in ``study/records/consent/`` (found through :mod:`importlib.resources`,
so an installed wheel has it too); a lab's approved text can also live in a folder of its own,
passed to :func:`latest_consent_file`, or as a file passed to :func:`load_consent`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from core.errors import ConfigError
from core.resources import shipped_dir
from study.records.participants import sha256_text

CONSENT_DIR: Path = shipped_dir("study.records", "consent")
_VERSION_RE = re.compile(r"consent_v(\d+)")


@dataclass(frozen=True)
class ConsentText:
    text: str
    version: str
    path: Path

    @property
    def sha256(self) -> str:
        return sha256_text(self.text)


def latest_consent_file(folder: Path = CONSENT_DIR) -> Path:
    """The ``consent_v<N>.md`` with the highest N in ``folder``."""
    found = []
    for p in Path(folder).glob("consent_v*.md"):
        m = _VERSION_RE.fullmatch(p.stem)
        if m:
            found.append((int(m.group(1)), p))
    if not found:
        raise ConfigError("consent", f"no consent_v<N>.md in {folder}")
    return max(found)[1]


def load_consent(path: Path | str | None = None) -> ConsentText:
    """Read a consent file (default: the newest version shipped); refuses an empty one."""
    p = Path(path) if path is not None else latest_consent_file()
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ConfigError("consent", f"{p} not found") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError("consent", f"{p} is not UTF-8 text ({exc})") from exc
    if not text.strip():
        raise ConfigError("consent", f"{p} is empty")
    return ConsentText(text=text, version=p.stem, path=p)
