"""Writing files: one atomic-write helper for the whole package.

Every file kinsens writes (generated kernels, the kernel cache, plots, batch
outputs and progress files) goes through :func:`write_atomic`: a temporary
file in the target folder, flushed and synced, given the permissions a newly
created file gets under the process umask (``0o666 & ~umask``), then renamed
over the target.  An interrupted write leaves the old file or the new one,
never a torn one, and no temporary file behind.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["write_atomic", "default_file_mode"]

_UMASK_LOCK = threading.Lock()


def default_file_mode() -> int:
    """Permission bits of a new regular file under the current umask (``0o666 & ~umask``)."""
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def write_atomic(path: str | os.PathLike[str], data: str | bytes | Callable[[IO[bytes]], None], *, mkdir: bool = True) -> Path:
    """Write *data* to *path* atomically.

    Parameters
    ----------
    path : path-like
        The target file.
    data : str, bytes or callable
        Text (written as UTF-8 with ``\\n`` line ends kept as given), bytes, or
        a function that writes into the binary file object it is given.
    mkdir : bool, default True
        Create the target's folder (and its parents) first.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    OSError
        When the folder is missing or unwritable, or the disk is full; the
        error names *path*, never the temporary file.
    """
    target = Path(os.fspath(path))
    folder = target.parent if str(target.parent) else Path(".")
    if mkdir:
        folder.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=str(folder))
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    try:
        with os.fdopen(fd, "wb") as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data.encode("utf-8") if isinstance(data, str) else data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, target)
    except OSError as exc:
        _unlink(tmp)
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    except BaseException:
        _unlink(tmp)
        raise
    return target


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass
