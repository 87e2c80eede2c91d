"""The consent text: versioned files ``consent/consent_v<N>.md`` (the version is the file name).

A lab adds its ethics-approved text as a new version file; every consent record stores the
version and the sha256 of the exact text shown (``study.records.Participant.submit_consent``),
so earlier records keep pointing at the text their participants read.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from core.errors import ConfigError
from study.records import sha256_text

CONSENT_DIR = Path(__file__).resolve().parent.parent / "consent"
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
