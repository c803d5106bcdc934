"""The hooks' errors. Each names what it is about (a file, a channel, the daemon) and the problem,
so that the message alone tells an animator or a TD what to fix."""

from __future__ import annotations


class HookError(Exception):
    """Anything the hooks refuse to do, with a message fit for a dialog."""


class FormatError(HookError):
    """A file that is not what it should be: `path: reason`."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


class MappingError(HookError):
    """Channels of a file that cannot be put on the scene's controllers."""


class DaemonError(HookError):
    """The daemon's API did not answer, or answered with an error."""
