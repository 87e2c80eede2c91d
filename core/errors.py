"""The project's small error hierarchy.

Every error the project raises on purpose derives from :class:`SwarmStudyError`, so the console
and the CLI can show a clear message instead of a traceback. Errors about bad data name the file
and the field that is wrong.
"""

from __future__ import annotations


class SwarmStudyError(Exception):
    """Base class of every error this project raises on purpose."""


class ConfigError(SwarmStudyError):
    """A configuration value is missing or out of range; names the field."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self) -> tuple[type, tuple[str, str]]:  # a worker process's error pickles
        return (type(self), (self.field, self.message))


class CourseError(SwarmStudyError):
    """A course file is malformed; names the file and the field."""

    def __init__(self, path: str, field: str, message: str) -> None:
        self.path = path
        self.field = field
        self.message = message
        super().__init__(f"{path}: {field}: {message}")

    def __reduce__(self) -> tuple[type, tuple[str, str, str]]:
        return (type(self), (self.path, self.field, self.message))


class LogError(SwarmStudyError):
    """A run folder cannot be written or read as the data contract says."""
