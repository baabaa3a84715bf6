"""Atomic file output: write to a temporary file beside the target, rename when done."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from .errors import OutputPathError

__all__ = ["atomic_write", "why_not_a_folder", "same_file"]


def why_not_a_folder(folder: str | Path) -> str | None:
    """Why ``folder`` cannot be made, where the nearest existing path at or above it is not
    a folder: ``"'f' is a file, not a folder"`` for the ``f`` of ``f/r.h5``; else None. A
    file there makes creating the folder fail with "File exists" or "Not a directory",
    which says nothing of which name is wrong."""
    p = Path(folder) if str(folder) else Path(".")
    while not os.path.lexists(p):
        if p == p.parent:
            return None
        p = p.parent
    if p.is_dir():
        return None
    return f"{str(p)!r} is a file, not a folder" if p.is_file() else f"{str(p)!r} is not a folder"


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` name one file: the same file under two names (a link) where
    both exist, else the same resolved path; an output that is an input would replace it."""
    a, b = Path(a), Path(b)
    try:
        return os.path.samefile(a, b) if a.exists() and b.exists() else a.resolve() == b.resolve()
    except (OSError, RuntimeError):
        return False


@contextmanager
def atomic_write(path: str | Path, *, hidden: bool = False) -> Iterator[str]:
    """Yield a temporary file name in ``path``'s folder. When the block ends without an
    error the file gets an ordinary mode (0666 less the umask; mkstemp makes 0600) and is
    renamed to ``path``; on any error (or interrupt) it is removed and ``path`` is untouched.
    An OSError while the file is made or written (a full disk, a folder that refuses new
    files) comes out as :class:`~taichi_shrink.errors.OutputPathError` naming ``path``."""
    p = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=("." if hidden else "") + p.name + ".", suffix=".tmp", dir=p.parent)
    except OSError as exc:
        why = why_not_a_folder(p.parent) or exc.strerror or exc
        raise OutputPathError(f"output file {str(p)!r} cannot be written: {why}") from None
    os.close(fd)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, p)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):        # the disk filled, the folder went away, ...
            raise OutputPathError(f"output file {str(p)!r} cannot be written: {exc.strerror or exc}; "
                                  "nothing was left under that name") from exc
        raise
