"""One exception family for every user-facing failure; the CLI turns it into one line + exit 2."""

from __future__ import annotations

from pathlib import Path


class DemograspError(Exception):
    """A failure the user can act on. The message names the file/field/frame and the problem."""

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        super().__init__(f"{self.path}: {message}" if self.path is not None else message)


class RecordingError(DemograspError):
    """A recording folder, video, audio or truth file is missing, unreadable or inconsistent."""


class CalibrationError(DemograspError):
    """A calibration file is missing, malformed or does not fit the images."""


class ConfigError(DemograspError):
    """A configuration or model file is missing or malformed."""
