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
import stat
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO

from kinsens.core.errors import ChainError, UsageError
from kinsens.core.resources import package_dir

__all__ = [
    "write_atomic",
    "default_file_mode",
    "check_output",
    "check_output_path",
    "check_output_folder",
    "read_regular",
    "read_input",
    "file_kind",
]

_UMASK_LOCK = threading.Lock()


def default_file_mode() -> int:
    """Permission bits of a new regular file under the current umask (``0o666 & ~umask``)."""
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def file_kind(mode: int) -> str:
    """How a file type is named in messages (``"a FIFO"``, ``"a character device"``, ...)."""
    for test, name in (
        (stat.S_ISREG, "a regular file"),
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISLNK, "a symbolic link"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def check_output(path: str | os.PathLike[str], *, inside_package: bool = False) -> Path:
    """Refuse an output path that kinsens must not replace; the one place every writer checks.

    Parameters
    ----------
    path : path-like
        The file about to be written (it need not exist).
    inside_package : bool, default False
        Allow a path inside the installed ``kinsens`` package (only
        ``kinsens generate`` of the committed kernels writes there).

    Returns
    -------
    Path
        *path*.

    Raises
    ------
    UsageError
        When *path* exists and is not a regular file (a symbolic link, a
        FIFO, a device node, a socket, a folder: it is never replaced), or
        lies inside the installed package (its chain files and kernels).
    """
    target = Path(os.fspath(path))
    try:
        st = os.lstat(target)
    except FileNotFoundError:
        pass
    except (OSError, ValueError):
        pass  # a path that cannot be examined fails when written, under its own name
    else:
        if not stat.S_ISREG(st.st_mode):
            raise UsageError(
                f"output {target} exists and is {file_kind(st.st_mode)}, not a regular file: "
                "refusing to replace it (remove it or choose another name)"
            )
    if not inside_package:
        try:
            resolved = target.resolve()
            package = package_dir().resolve()
        except (OSError, RuntimeError, ValueError):
            return target
        if _inside(resolved, package):
            raise UsageError(f"output {target} is inside the installed kinsens package ({package}): choose another place")
    return target


def _alternatives(suffixes: Sequence[str]) -> str:
    return suffixes[0] if len(suffixes) == 1 else f"{', '.join(suffixes[:-1])} or {suffixes[-1]}"


def _folder_problem(folder: Path) -> str | None:
    """Why *folder* cannot hold a new file (missing, a file, not writable), or None."""
    if folder.is_dir():
        if not os.access(folder, os.W_OK | os.X_OK):
            return f"the output folder {str(folder)!r} is not writable"
        return None
    # the nearest part of the path that exists: a regular file there is named as such
    for above in (folder, *folder.parents):
        try:
            st = os.stat(above)
        except (OSError, ValueError):
            continue
        if not stat.S_ISDIR(st.st_mode):
            return f"the output folder {str(above)!r} is {file_kind(st.st_mode)}, not a folder"
        break
    return f"no such folder {str(folder)!r} (the output folder does not exist; kinsens creates none)"


def check_output_path(
    path: str | os.PathLike[str],
    suffixes: Sequence[str] | None = None,
    *,
    what: str = "output",
    inside_package: bool = False,
) -> Path:
    """The one rule for a file a command writes, checked before any work is done.

    The file's extension is one of *suffixes* in any letter case (``x.TOML``
    is a ``.toml`` file); its folder exists, is a folder and is writable (a
    missing folder is refused, never created); and the file is not something
    kinsens must not replace (:func:`check_output`).

    Parameters
    ----------
    path : path-like
        The file to write.
    suffixes : sequence of str, optional
        The accepted extensions, lower case with the dot (``(".csv", ".json")``).
    what : str
        How the path is named in messages (``"--out"``, ``"--plot"``).
    inside_package : bool
        See :func:`check_output`.

    Raises
    ------
    UsageError
        One line naming the path and what is wrong.
    """
    p = check_output(path, inside_package=inside_package)
    alts = _alternatives(suffixes) if suffixes else ""
    if suffixes and p.suffix.lower() not in suffixes:
        raise UsageError(f"{what} {str(p)!r} must name a {alts} file (got {p.suffix or 'no extension'!r})")
    if p.is_dir():
        raise UsageError(f"{what} {str(p)!r} is a folder, not a {alts + ' ' if alts else ''}file")
    problem = _folder_problem(p.parent if str(p.parent) else Path("."))
    if problem:
        raise UsageError(f"{what} {str(p)!r}: {problem}")
    return p


def check_output_folder(path: str | os.PathLike[str], *, what: str = "output") -> Path:
    """The same rule for a folder a command writes into (``generate --out DIR``).

    The folder may be new (it is created when written), but what holds it
    must exist: ``--out nodir/sub`` is refused, and so is a path naming a file.
    """
    p = Path(os.fspath(path))
    try:
        st = os.stat(p)
    except (OSError, ValueError):
        problem = _folder_problem(p.parent if str(p.parent) else Path("."))
        if problem:
            raise UsageError(f"{what} {str(p)!r}: {problem}") from None
        return p
    if not stat.S_ISDIR(st.st_mode):
        raise UsageError(f"{what} {str(p)!r} is {file_kind(st.st_mode)}, not a folder")
    problem = _folder_problem(p)
    if problem:
        raise UsageError(f"{what} {str(p)!r}: {problem}")
    return p


def read_regular(path: str | os.PathLike[str], limit: int) -> bytes:
    """Read at most ``limit + 1`` bytes of a regular file, never blocking on a FIFO or a device.

    The file type is checked with ``os.stat`` before opening and with
    ``os.fstat`` on the opened descriptor (opened non-blocking, so a FIFO
    cannot hang the open); anything but a regular file is refused.

    Raises
    ------
    OSError
        Also (``errno`` None, ``strerror`` saying what the file is) for a
        file that is not a regular file.
    """
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise OSError(None, f"{file_kind(st.st_mode)}, not a regular file", os.fspath(path))
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # swapped between the stat and the open
            raise OSError(None, f"{file_kind(st.st_mode)}, not a regular file", os.fspath(path))
        chunks = []
        left = limit + 1
        while left > 0:
            chunk = os.read(fd, min(left, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_input(path: str | os.PathLike[str], label: str, kind: str, limit: int, hint: str = "") -> bytes:
    """The bytes of an input file (chain, batch, design, URDF), every failure one line.

    The one reader of user input files: a folder, a FIFO, a device or a socket
    is refused without being opened blocking (:func:`read_regular`).

    Parameters
    ----------
    path : path-like
        The file.
    label : str
        How the file is named in messages.
    kind : str
        What the file is ("chain file", "URDF file", ...).
    limit : int
        Largest size accepted (bytes).
    hint : str, optional
        Added to the message of a missing file.

    Raises
    ------
    ChainError
        Naming *label*: no such file, a folder, not a regular file, unreadable,
        larger than *limit*, or a path that is not valid.
    """
    try:
        if os.path.isdir(path):
            raise ChainError(f"is a directory, not a {kind}", label)
        raw = read_regular(path, limit)
    except ChainError:
        raise
    except FileNotFoundError:
        raise ChainError(f"no such {kind}" + (f" ({hint})" if hint else ""), label) from None
    except OSError as exc:
        raise ChainError(f"cannot read file ({exc.strerror or exc})", label) from None
    except ValueError:  # e.g. a NUL character in the path
        raise ChainError("not a valid file path", label) from None
    if len(raw) > limit:
        raise ChainError(f"file larger than {limit} bytes", label)
    return raw


def write_atomic(
    path: str | os.PathLike[str],
    data: str | bytes | Callable[[IO[bytes]], None],
    *,
    mkdir: bool = False,
    inside_package: bool = False,
) -> Path:
    """Write *data* to *path* atomically.

    Parameters
    ----------
    path : path-like
        The target file.
    data : str, bytes or callable
        Text (written as UTF-8 with ``\\n`` line ends kept as given), bytes, or
        a function that writes into the binary file object it is given.
    mkdir : bool, default False
        Create the target's folder first (only it: the folder holding it must
        exist, see :func:`check_output_folder`).  Without it a missing folder
        is refused, as :func:`check_output_path` refuses it.
    inside_package : bool, default False
        Allow a target inside the installed package (see :func:`check_output`).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    OSError
        When the folder is unwritable or the disk is full; the error names
        *path*, never the temporary file.
    UsageError
        When *path* may not be replaced (see :func:`check_output`), or its
        folder is missing (without *mkdir*) or is a file.
    """
    target = check_output(path, inside_package=inside_package)
    folder = target.parent if str(target.parent) else Path(".")
    if mkdir:
        check_output_folder(folder)
        try:
            folder.mkdir(exist_ok=True)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(folder)) from None
    elif not folder.is_dir():
        raise UsageError(f"output {str(target)!r}: {_folder_problem(folder)}")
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
