"""The error hierarchy users catch; defined with the stages so they depend on nothing above."""
from stages.errors import (  # noqa: F401
    AnimzError, ConfigError, CorruptChunkError, FormatError, FrameNotFoundError, InputError,
    ToleranceError, TruncatedError,
)
