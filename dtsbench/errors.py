"""The one exception family users see: a one-line message that names the file and the fault."""
from __future__ import annotations

import os


class DtsbenchError(Exception):
    """Base of every error dtsbench reports to a user; the CLI prints it as one line and exits 2."""


class _PathError(DtsbenchError):
    """``Error(path, "what is wrong")`` reads ``path: what is wrong`` (just the message without a path)."""

    def __init__(self, path: "str | os.PathLike[str] | None", message: str):
        self.path = None if path is None else os.fspath(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class DataError(_PathError):
    """Bad input on disk: ``DataError(path, "what is wrong")`` reads ``path: what is wrong``."""


class PluginError(DtsbenchError):
    """A segmenter, fuser or reader plugin that cannot be found, built, or that misbehaved."""


class CheckpointError(DtsbenchError):
    """A weights file that is not a usable checkpoint for the requested model."""


class OutputError(_PathError):
    """An output that cannot be written: ``OutputError(path, "what is wrong")`` reads ``path: what is wrong``."""
