"""The service's exception hierarchy. Exceptions carry their data as attributes."""

from __future__ import annotations

from pathlib import Path

__all__ = ["ConfigError", "FileFormatError", "FlightsvcError", "SequenceFormatError"]


class FlightsvcError(Exception):
    """Base class of every error flightsvc raises on purpose."""


class ConfigError(FlightsvcError):
    """A configuration value is missing or invalid; ``key`` names it, ``source`` (when known) the
    file it came from (the message then starts with it)."""

    def __init__(self, key: str, message: str, *, source: str | None = None) -> None:
        text = f"config {key}: {message}"
        super().__init__(f"{source}: {text}" if source else text)
        self.key, self.detail, self.source = key, message, source

    def from_source(self, source: str) -> ConfigError:
        """This error naming the file ``source`` (itself when it already names one)."""
        return self if self.source else ConfigError(self.key, self.detail, source=source)


class FileFormatError(FlightsvcError):
    """A file is corrupt, truncated or not what its name claims.

    ``offset`` is the byte offset (or line number for text formats, see ``unit``) where the
    problem was found, ``None`` when it concerns the whole file.
    """

    def __init__(
        self, path: str | Path, message: str, offset: int | None = None, unit: str = "byte",
    ) -> None:
        where = f" at {unit} {offset}" if offset is not None else ""
        super().__init__(f"{path}{where}: {message}")
        self.path = Path(path)
        self.offset = offset
        self.unit = unit


class SequenceFormatError(FileFormatError):
    """A sequence directory (canonical or public layout) is malformed."""
