"""Atomic outputs: write under a temporary name beside the target, rename when complete."""
from __future__ import annotations

import errno
import os
from contextlib import contextmanager, nullcontext


@contextmanager
def atomic_output(path: str, keep_suffix: bool = True, make_folder: bool = False):
    """Yield a temporary path beside ``path``; on success rename it to ``path``, on any error
    remove it, so the final name only ever holds a complete file. ``keep_suffix`` keeps the
    extension last (USD picks its file format by extension); ``make_folder``: a missing folder
    of ``path`` is made (as USD makes a layer's), and removed again if the write fails."""
    base, ext = os.path.splitext(path)
    tmp = f"{base}.tmp-{os.getpid()}{ext}" if keep_suffix else f"{path}.tmp-{os.getpid()}"
    with made_folder(os.path.dirname(path), about=path) if make_folder else nullcontext():
        try:
            yield tmp
            os.replace(tmp, path)
        except OSError as exc:
            named = naming(exc, tmp, path)
            if named is exc:
                raise
            raise named from exc
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)


@contextmanager
def made_folder(folder: str, about: str | None = None):
    """``folder`` made, with its missing parents, for the block; the folders made are removed
    again when the block fails (empty ones, deepest first), so a failed output into a new folder
    leaves nothing behind. ``about``: the output an error making them names (a file in the way)."""
    made = _missing_folders(folder)
    if made:
        try:
            os.makedirs(made[0], exist_ok=True)
        except OSError as exc:
            if about is None:
                raise
            raise OSError(exc.errno, exc.strerror, about) from exc
    try:
        yield
    except BaseException:
        for each in made:
            try:
                os.rmdir(each)
            except OSError:
                break
        raise


def _missing_folders(folder: str) -> list:
    """``folder`` and its ancestors that do not exist yet, deepest first."""
    missing = []
    while folder and not os.path.lexists(folder):
        missing.append(folder)
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    return missing


FULL = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT, None)   # no room for the output (None: numpy's short write)


def naming(exc: OSError, tmp: str, path: str) -> OSError:
    """``exc`` as the user should read it: about ``path``, the output they named, where it was
    about our temporary ``tmp`` (its file name or its message), or about no file at all and
    says the output had no room (a full disk: ENOSPC, EFBIG, a short write). Any other error
    without a file name (an I/O error reading the source) is left as it is, not blamed on the output."""
    if tmp in (exc.filename, exc.filename2) or (exc.filename is None and exc.errno in FULL
                                                and tmp not in str(exc) and path not in str(exc)):
        return OSError(exc.errno, exc.strerror or f"write failed ({exc})", path)
    if exc.filename is None and tmp in str(exc):
        return OSError(str(exc).replace(tmp, path))
    return exc


def read_error(exc: OSError, source: str) -> OSError:
    """``exc``, raised reading ``source`` (an .animz, a source package), naming it when it names
    no file (a bad disk's EIO): not to pass for an error of the output being written (``naming``)."""
    return OSError(exc.errno, exc.strerror or str(exc), exc.filename or source)


def remove_stale(folder: str, pid_of, remove) -> None:
    """``remove(path)`` each entry of ``folder`` that is the temporary of a process that is gone:
    ``pid_of(entry)``, the PID its name holds (digits) or None when it is no temporary."""
    try:
        entries = os.listdir(folder)
    except OSError:
        return
    for entry in entries:
        pid = pid_of(entry)
        if pid is not None and pid.isdigit() and not running(int(pid)):
            remove(os.path.join(folder, entry))


def running(pid: int) -> bool:
    """Whether process ``pid`` may still write: it exists and is not a zombie (a killed
    worker stays one until something reaps it, which can take a while in a container)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            if fh.read().rsplit(")", 1)[-1].split()[0] == "Z":
                return False
    except (OSError, IndexError):
        pass  # no /proc (not Linux), or the process is gone: os.kill decides
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True
