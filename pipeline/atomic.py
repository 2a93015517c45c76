"""Atomic outputs: write under a temporary name beside the target, rename when complete."""
from __future__ import annotations

import os
from contextlib import contextmanager


@contextmanager
def atomic_output(path: str, keep_suffix: bool = True):
    """Yield a temporary path beside ``path``; on success rename it to ``path``, on any error
    remove it, so the final name only ever holds a complete file. ``keep_suffix`` keeps the
    extension last (USD picks its file format by extension)."""
    base, ext = os.path.splitext(path)
    tmp = f"{base}.tmp-{os.getpid()}{ext}" if keep_suffix else f"{path}.tmp-{os.getpid()}"
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
