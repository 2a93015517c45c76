"""animz pipeline: composes the stages into the streaming encoder, the container and the decoder."""
__version__ = "0.9.0"


def open(path: str):  # noqa: A001 - the documented entry point is pipeline.open
    """Open an .animz file for random access; see pipeline.decoder.Reader."""
    from pipeline.decoder import Reader
    return Reader(path)
