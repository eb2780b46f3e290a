"""File handling shared by the writers: atomic replacement, permissions, same-file checks."""

from __future__ import annotations

import contextlib
import os
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_output", "path_first", "same_file", "target_mode"]


def same_file(a: Path, b) -> bool:
    """Whether ``a`` and ``b`` name the same existing file."""
    try:
        return Path(a).exists() and Path(b).exists() and os.path.samefile(a, b)
    except OSError:
        return False


def target_mode(path: Path) -> int:
    """Permissions for a new output: those of the file it replaces, else 0o666 less the umask."""
    try:
        return path.stat().st_mode & 0o777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


@contextlib.contextmanager
def atomic_output(path: Path, suffix: str = ".tmp") -> Iterator[str]:
    """Yield a temporary file name next to ``path``; on success it replaces ``path``.

    The temporary file is made in the same folder (so the rename is atomic)
    and given the permissions :func:`target_mode` says; on any failure it is
    removed and an existing ``path`` is left unchanged.
    """
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, target_mode(path))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def path_first(writer: str, first, new: str) -> bool:
    """Whether a writer was called in its old order, the path first (warned once per call).

    Writers take what they write first and the path after it, ``writer(obj, path)``; the
    first argument being a ``str`` or ``os.PathLike`` is unambiguous (no written object is one).
    """
    if not isinstance(first, (str, os.PathLike)):
        return False
    warnings.warn(f"{writer}(path, ...) is deprecated: write {writer}({new}) (what is written first, "
                  "then the path); the old order stops working in the next release",
                  DeprecationWarning, stacklevel=3)
    return True
