"""The allocator in animz's own process: the encoder's large blocks straight from the OS, a
reader's freed frames reused.

glibc serves blocks under its mmap threshold from the heap, and raises that threshold (up to
32 MiB) each time a large mapped block is freed. An interval's frames (a megabyte each on a
100k-vertex mesh) then land in the heap between longer-lived small objects, and once freed
they stay resident (55 MB of the 100k-vertex crowd's peak, 384 -> 329 MB). A fixed threshold maps
every block of at least ``THRESHOLD`` bytes and unmaps it when freed. The encoder sets it
only for tracks whose frames are that large: below, the heap's reuse is faster (no page
faults) and the fragmentation small.

Decoding wants the opposite (``reuse_freed_memory``): the frames a reader hands out are freed
by its caller one by one, and glibc gives each new one fresh pages (a mapping for a block of
128 KiB or more, the heap's top trimmed past 128 KiB free), each page a fault: about 3 us on
the VMs measured, a third of ``Reader.frames()`` on the 100k-vertex crowd and more on small
meshes' chunks. Thresholds raised to their largest make the next frames reuse those blocks.

The settings are process-wide and glibc cannot return to its dynamic threshold, so only the
animz command, which owns its process, allows them (``claim_process``; a program that owns
its process may call it too); a program calling ``encode_file`` or ``open`` keeps its
allocator as it was.
"""
from __future__ import annotations

import ctypes
import functools
import os
import sys

THRESHOLD = 1 << 20
REUSE_MMAP_THRESHOLD = 32 << 20   # glibc's largest (64-bit): smaller blocks come from the heap
REUSE_TRIM_THRESHOLD = 256 << 20  # and this much freed heap is kept for the next blocks
# an encode's: glibc's own dynamic one at its largest (twice the mmap threshold's), so freed
# heap beyond it goes back to the system; its default 128 KiB, fixed, gave a cow encode after
# a decode 7,900-8,500 page faults against 1,400 dynamic and 0-20 at this (medians of 5)
ENCODE_TRIM_THRESHOLD = 2 * REUSE_MMAP_THRESHOLD
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
_CLAIMED = False
_REUSING = False  # the reader's setting is on (a fork inherits it with the allocator's state)


def claim_process() -> None:
    """The process is animz's own (the command line): its encoder and readers may set its
    allocator (``map_large_blocks``, ``reuse_freed_memory``)."""
    global _CLAIMED
    _CLAIMED = True


def map_large_blocks_if_claimed() -> bool:
    """``map_large_blocks`` in a process animz owns; elsewhere nothing. Whether set."""
    return _CLAIMED and map_large_blocks()


def reuse_freed_memory_if_claimed() -> bool:
    """``reuse_freed_memory`` in a process animz owns (once, until an encode); elsewhere
    nothing. Whether on."""
    return _CLAIMED and (_REUSING or reuse_freed_memory())


def encoding_if_claimed() -> None:
    """An encode starts in a process animz owns: freed heap beyond ``ENCODE_TRIM_THRESHOLD``
    goes back to the system again after a reader kept more (an `animz batch` that opened its
    outputs to skip them, the bench's decodes between its encodes)."""
    global _REUSING
    if _CLAIMED and _REUSING:
        mallopt = _mallopt()
        if mallopt is not None:
            mallopt(_M_TRIM_THRESHOLD, ENCODE_TRIM_THRESHOLD)
        _REUSING = False


def map_large_blocks(threshold: int = THRESHOLD) -> bool:
    """Fix the allocator's mmap threshold (glibc only; elsewhere nothing to do). Whether set."""
    mallopt = _mallopt()
    return mallopt is not None and mallopt(_M_MMAP_THRESHOLD, int(threshold)) == 1


def reuse_freed_memory() -> bool:
    """Keep freed blocks for the next ones: the mmap threshold at its largest, then (only if
    that held: setting either stops glibc's dynamic threshold) the trim threshold raised.
    Whether set."""
    global _REUSING
    mallopt = _mallopt()
    if mallopt is None or mallopt(_M_MMAP_THRESHOLD, REUSE_MMAP_THRESHOLD) != 1:
        return False
    _REUSING = mallopt(_M_TRIM_THRESHOLD, REUSE_TRIM_THRESHOLD) == 1
    return _REUSING


@functools.lru_cache(maxsize=None)
def _mallopt():
    """glibc's mallopt, or None (another platform or C library: no such thresholds)."""
    try:  # glibc names itself here (musl and others do not)
        glibc = sys.platform.startswith("linux") and os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")
    except (ValueError, OSError, AttributeError):
        glibc = False
    if not glibc:
        return None
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return None
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt
