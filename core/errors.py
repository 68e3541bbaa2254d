"""The limbscope exception hierarchy.

An exception means bad input or a bug; a failure to *find* something in an
image is data (``None`` plus a reason), never an exception.  Every
``LimbscopeError`` message is one line that names the file or option and what
is wrong; the command line prints it and exits with status 2.
"""

from __future__ import annotations

from pathlib import Path


class LimbscopeError(Exception):
    """Bad input or bad usage: printed as one line, exit status 2."""

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        text = " ".join(str(message).split())  # always one line
        super().__init__(f"{self.path}: {text}" if self.path is not None else text)


class FormatError(LimbscopeError):
    """A file does not follow FORMATS.md (malformed TOML, wrong format string, bad field)."""


class SessionError(LimbscopeError):
    """A session folder is inconsistent (missing streams, path escapes, frame counts)."""


class CalibrationError(LimbscopeError):
    """A calibration is missing a camera or holds invalid numbers.

    (NaN, a singular K, an R that is not a rotation.)
    """


class VideoError(LimbscopeError):
    """A video or image folder cannot be read, is empty, corrupt or of the wrong size."""


class ResultsError(LimbscopeError):
    """Results files are missing or do not follow FORMATS.md section 3."""


class RegistryError(LimbscopeError):
    """The patient registry is missing, empty or inconsistent."""
