"""Atomic file writes: write to a temporary file next to the target, then rename it over the target.

Every writer in :mod:`torchhdr.io` goes through :func:`atomic_write`, so a crash, a full disk or a failing encoder
never leaves a half-written output behind and never destroys an existing file.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

from ..core.errors import ImageWriteError, TorchHDRError

__all__ = ["atomic_write"]

_UMASK_LOCK = threading.Lock()


def _current_umask() -> int:
    # os.umask can only be read by setting it; do it under a lock and restore it at once.
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def _remove_quietly(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Context manager that yields a temporary path and renames it over ``path`` when the block succeeds.

    The temporary file lives in the same folder as ``path`` (so the final :func:`os.replace` is atomic on POSIX and
    Windows) and keeps the suffix of ``path`` (so writers that pick the format from the extension, such as OpenCV or
    Pillow, write the right format). Missing parent folders are created. The temporary file is created empty; the
    block must write it (overwriting is fine). On success the file gets the usual permissions (``0o666 & ~umask``,
    or those of the file it replaces) and is moved over ``path``. On any error the temporary file is removed and
    an existing ``path`` is left untouched.

    Args:
        path: the final output file.

    Yields:
        :class:`pathlib.Path` of the temporary file to write.

    Raises:
        ImageWriteError: the parent folder cannot be created, the temporary file cannot be created, the block
            raised an error (chained as ``__cause__``; torchhdr's own typed errors pass through unchanged), the
            block left no file or an empty file, or the final rename failed. The message names ``path``.

    Example:
        >>> import tempfile, pathlib
        >>> out = pathlib.Path(tempfile.mkdtemp()) / "sub" / "note.txt"
        >>> with atomic_write(out) as tmp:
        ...     _ = tmp.write_text("hello")
        >>> out.read_text()
        'hello'
    """
    final = Path(path)
    if final.is_dir():
        raise ImageWriteError(f"{final}: cannot write a file here, the path is an existing folder")
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ImageWriteError(f"{final}: cannot create the parent folder {final.parent}: {exc}") from exc
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=final.suffix or ".tmp", dir=final.parent)
    except OSError as exc:
        raise ImageWriteError(f"{final}: cannot create a temporary file in {final.parent}: {exc}") from exc
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
    except TorchHDRError:
        _remove_quietly(tmp)
        raise
    except Exception as exc:
        _remove_quietly(tmp)
        raise ImageWriteError(f"{final}: writing failed: {type(exc).__name__}: {exc}") from exc
    except BaseException:
        _remove_quietly(tmp)
        raise
    try:
        size = tmp.stat().st_size
    except OSError:
        raise ImageWriteError(f"{final}: writing failed: the writer left no file at {tmp}") from None
    if size == 0:
        _remove_quietly(tmp)
        raise ImageWriteError(f"{final}: writing failed: the writer produced an empty file")
    try:
        try:
            mode = final.stat().st_mode & 0o7777
        except OSError:
            mode = 0o666 & ~_current_umask()
        os.chmod(tmp, mode)
        os.replace(tmp, final)
    except OSError as exc:
        _remove_quietly(tmp)
        raise ImageWriteError(f"{final}: cannot move the finished file into place: {exc}") from exc
