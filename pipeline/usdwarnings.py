"""USD's warnings, which its C++ prints on file descriptor 2, held back around a USD call: the
command line writes one line per problem and nothing else, so warnings that say nothing to the
user are dropped and any other is written out as USD wrote it."""
from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager

EVERY_WARNING = re.compile("")   # for a call whose failures the caller reports itself, in one line
HARMLESS = re.compile(
    r"Upgrading crate file .* timecode or timecode\[\] value type"   # USD writes the crate version they need (0.9)
    r"|Resolution of first udim tile gave ambig")   # a UDIM pattern in a package: animz names its tiles itself


@contextmanager
def usd_warnings_dropped(drop: re.Pattern = HARMLESS):
    """What is written on file descriptor 2 while the block runs, held back, then written out
    but for the lines ``drop`` finds something in."""
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:   # no file descriptor 2 (a process started with it closed): nothing to hold
        yield
        return
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            kept = [line for line in held.read().splitlines(keepends=True)
                    if not drop.search(line.decode("utf-8", "replace"))]
            if kept:
                os.write(2, b"".join(kept))
