"""Typed errors: every failure a user can cause ends in one of these, with a one-line message."""


class AnimzError(Exception):
    """Base class of every error animz reports to the user."""


class InputError(AnimzError):
    """The source (USD stage, OBJ sequence, glTF file) cannot be read or is not valid."""


class ConfigError(AnimzError):
    """An option or run configuration is invalid."""


class ToleranceError(AnimzError):
    """The requested error bound cannot be met or makes no sense."""


class FormatError(AnimzError):
    """A container is not an .animz file, or its structure is damaged."""


class TruncatedError(FormatError):
    """A container ends before a structure it declares."""


class CorruptChunkError(FormatError):
    """A chunk failed its checksum; it is never decoded."""

    def __init__(self, message, track=None, frames=None):
        super().__init__(message)
        self.track = track
        self.frames = frames


class FrameNotFoundError(AnimzError):
    """The requested time or track is not in the container."""


class IncompleteFileError(FormatError):
    """A container was cut (while written, or truncated): a full decode is refused unless asked for."""
