"""Keep the encoder's resident set at what it holds: large blocks straight from the OS.

glibc serves blocks under its mmap threshold from the heap, and raises that threshold (up to
32 MiB) each time a large mapped block is freed. An interval's frames (a megabyte each on a
100k-vertex mesh) then land in the heap between longer-lived small objects, and once freed
they stay resident (55 MB of the 100k-vertex crowd's peak, 384 -> 329 MB). A fixed threshold maps
every block of at least ``THRESHOLD`` bytes and unmaps it when freed. The encoder sets it
only for tracks whose frames are that large: below, the heap's reuse is faster (no page
faults) and the fragmentation small.

The setting is process-wide and glibc cannot return to its dynamic threshold, so only the
animz command, which owns its process, allows it (``claim_process``); a program calling
``encode_file`` keeps its allocator as it was.
"""
from __future__ import annotations

import ctypes
import functools
import sys

THRESHOLD = 1 << 20
_M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter
_CLAIMED = False


def claim_process() -> None:
    """The process is animz's own (the command line): the encoder may set its allocator."""
    global _CLAIMED
    _CLAIMED = True


def map_large_blocks_if_claimed() -> bool:
    """``map_large_blocks`` in a process animz owns; elsewhere nothing. Whether set."""
    return _CLAIMED and map_large_blocks()


@functools.lru_cache(maxsize=None)  # once a process: encodes in a loop pay nothing
def map_large_blocks(threshold: int = THRESHOLD) -> bool:
    """Fix the allocator's mmap threshold (glibc only; elsewhere nothing to do). Whether set."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt, and no such threshold
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt(_M_MMAP_THRESHOLD, int(threshold)) == 1
