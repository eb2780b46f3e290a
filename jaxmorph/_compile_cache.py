"""Compile once per machine: JAX's persistent compilation cache in a per-user folder.

`enable_compilation_cache` points JAX's persistent compilation cache at a
per-user cache folder (``platformdirs.user_cache_dir("jaxmorph")``, one
sub-folder per jax/jaxlib version), so that the XLA executables compiled by
one run are loaded, not compiled again, by the next.  The ``jaxmorph``
command switches it on for every sub-command.

What JAX does with the folder (read in jax's ``_src/compilation_cache.py``,
``_src/lru_cache.py`` and ``_src/compiler.py``, jax 0.10):

- An entry is one file ``<key>-cache``: the zlib- (or zstd-) compressed
  serialized executable.  The key hashes the lowered module, the compile
  options, the backend and the jax/jaxlib versions, so a stale entry is never
  picked up for other code; it is only wasted space.
- Reading an entry that fails (a truncated or corrupt file fails to
  decompress: zlib checks an Adler-32 sum) is caught in ``compiler._cache_read``
  and turned into a ``UserWarning``; JAX then compiles as if the entry were
  missing.  It is fatal only under ``jax_raise_persistent_cache_errors``.
- JAX's own file cache writes an entry with a plain ``Path.write_bytes``
  (not atomic) and, with no size limit set, takes no lock: a second process
  can read a half-written entry (a warning and a recompile), and a process
  killed while writing leaves a truncated entry that JAX's ``put`` then never
  replaces (it skips keys that exist), so every later run warns and compiles.
- A module with host callbacks is never written (``compiler._cache_write``):
  ``eqx.error_if`` under the default ``EQX_ON_ERROR=raise``, ``lineax`` /
  ``optimistix`` solves with ``throw=True``, ``jax.pure_callback``,
  ``jax.debug.print`` all add one, so such a function compiles in every
  process.

So jaxmorph installs its own small file cache in JAX's place (`_AtomicFileCache`,
same file names): an entry is written to a temporary file in the same folder
and moved over its name with `os.replace`, atomic on POSIX and Windows, so a
reader sees the old entry, no entry or the whole new one, never a part; and
``put`` replaces an entry that exists, so an entry JAX could not read is
rewritten by the compile that follows.  Two processes compiling the same
function both write it; the last rename wins and both files are whole.  If
JAX's private cache hooks are missing (a JAX version that moved them), the
plain ``jax_compilation_cache_dir`` setting is used and the behaviour above
applies (never fatal, a warning at most).
"""

from __future__ import annotations

import os
import tempfile
import time
import warnings
from pathlib import Path

import jax

__all__ = ["enable_compilation_cache"]

ENV_VAR = "JAXMORPH_CACHE_DIR"
_OFF = {"off", "0", "false", "no", "none"}

# Thresholds: jaxmorph compiles hundreds of small and mid-size functions
# (251 cacheable ones in the demo, 0.02-8 s each on 2 cores); JAX's default
# writes only compiles of >= 1 s.  Loading an entry took 5-8 ms on average
# in the demo (benchmarks/bench_first_use.py), less than the smallest
# compile: caching every compile saved 28.3 s of the first run's 29.6 s of
# cacheable compiling, against 23.8 s at a 0.05 s threshold and 19.1 s at
# JAX's 1 s default.
MIN_COMPILE_TIME_SECS = 0.0
# -1: no size floor, and stops JAX from raising it for the filesystem.
MIN_ENTRY_SIZE_BYTES = -1

_CACHE_SUFFIX = "-cache"  # JAX's LRUCache file naming, kept so either can read the folder
_TMP_PREFIX = ".tmp-"
_STALE_TMP_SECS = 24 * 3600

_enabled: Path | None = None


def _version_folder() -> str:
    import jaxlib

    return f"jax-{jax.__version__}-jaxlib-{jaxlib.__version__}"


def default_cache_dir() -> Path:
    """The per-user base folder: ``platformdirs.user_cache_dir("jaxmorph")``.

    (``~/.cache/jaxmorph`` on Linux, ``~/Library/Caches/jaxmorph`` on macOS,
    ``%LOCALAPPDATA%\\jaxmorph\\Cache`` on Windows.)
    """
    import platformdirs

    return Path(platformdirs.user_cache_dir("jaxmorph", appauthor=False))


def _resolve(path) -> Path | None:
    """The base folder to use (``None``: off), from ``path``, the environment or the default."""
    env = os.environ.get(ENV_VAR, "").strip()
    if env.lower() in _OFF:
        return None
    if path is not None:
        source, chosen = "path", Path(os.fspath(path)).expanduser()
    elif env:
        source, chosen = ENV_VAR, Path(env).expanduser()
    else:
        return default_cache_dir()
    if not chosen.is_absolute():
        # A relative folder would land in the user's working folder (or the project's).
        raise ValueError(
            f"{source}: the compilation cache folder must be an absolute path, got {str(chosen)!r}"
        )
    return chosen


class _AtomicFileCache:
    """JAX's ``CacheInterface`` over one folder, with atomic, replacing writes (see the module notes)."""

    def __init__(self, path: Path):
        self._path = path

    def get(self, key: str) -> bytes | None:
        if not key:
            raise ValueError("key cannot be empty")
        try:
            return (self._path / f"{key}{_CACHE_SUFFIX}").read_bytes()
        except FileNotFoundError:
            return None

    def put(self, key: str, value: bytes) -> None:
        if not key:
            raise ValueError("key cannot be empty")
        fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, dir=self._path)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(value)
            os.replace(tmp, self._path / f"{key}{_CACHE_SUFFIX}")
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise


def _install(folder: Path) -> None:
    """Point JAX at ``folder`` through `_AtomicFileCache` (or the plain setting)."""
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_SECS)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", MIN_ENTRY_SIZE_BYTES)
    try:
        from jax._src import compilation_cache as cc
        from jax._src.compilation_cache_interface import CacheInterface

        cache_class = type("_JaxmorphFileCache", (_AtomicFileCache, CacheInterface), {"__module__": __name__})
        cache = cache_class(folder)
        if cc._cache is not None:  # another folder was in use: start over
            cc.reset_cache()
        with cc._cache_initialized_mutex:
            cc._cache = cache
            cc._cache_initialized = True
    except (ImportError, AttributeError, TypeError):  # pragma: no cover - a JAX that moved them
        pass  # JAX's own LRUCache reads the same folder (non-atomic writes, see above)


def _remove_stale_temporaries(folder: Path) -> None:
    """Temporary files left by a process killed while writing an entry (older than a day)."""
    now = time.time()
    for tmp in folder.glob(f"{_TMP_PREFIX}*"):
        try:
            if now - tmp.stat().st_mtime > _STALE_TMP_SECS:
                tmp.unlink()
        except OSError:
            pass


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Switch on JAX's persistent compilation cache in a per-user folder.

    After this call, every executable JAX compiles is saved in the folder,
    and later processes load it instead of compiling it again.  The ``jaxmorph``
    command calls this for every sub-command (``--no-cache`` skips it);
    library users call it once, before their first compile, e.g. at the top
    of a script.  Only compilation is saved: tracing and lowering the Python
    functions still happen in every process.

    Arguments:
        path: the base folder (absolute; ``~`` is expanded).  Default:
            ``$JAXMORPH_CACHE_DIR`` if set, else the platform's per-user cache
            folder, ``platformdirs.user_cache_dir("jaxmorph")``
            (``~/.cache/jaxmorph`` on Linux).  Entries go to a sub-folder per
            jax/jaxlib version, ``<base>/jax-<version>-jaxlib-<version>``, so
            old versions' folders can simply be deleted.

    Returns:
        The folder the entries are written to, or ``None`` when the cache is
        off: ``JAXMORPH_CACHE_DIR=off`` (also ``0``, ``false``, ``no``,
        ``none``) turns it off even where ``path`` is given, and a folder that
        cannot be created turns it off with a warning.

    Raises:
        ValueError: ``path`` (or ``$JAXMORPH_CACHE_DIR``) is a relative path:
            the cache is never written into the working folder or the project
            by accident.  An absolute path inside them is taken as asked.

    Notes:
        A truncated or corrupt entry costs a ``UserWarning`` and a compile,
        after which the entry is rewritten; two processes may share the folder
        at once (entries are written to a temporary file and renamed into
        place).  The folder is created readable and writable by its owner
        only: JAX trusts its entries (loading one runs its code), so it must
        not be shared with other users.  Nothing is ever evicted; delete the
        folder to reclaim the space (it is safe to delete at any time).
        Calling this again with the same folder does nothing; with another
        folder, it switches.
    """
    global _enabled
    base = _resolve(path)
    if base is None:
        return None
    folder = base / _version_folder()
    if _enabled == folder:
        return folder
    try:
        base.mkdir(mode=0o700, parents=True, exist_ok=True)
        folder.mkdir(mode=0o700, exist_ok=True)
    except OSError as exc:
        warnings.warn(f"jaxmorph: compilation cache off, cannot create {folder}: {exc}", stacklevel=2)
        return None
    _remove_stale_temporaries(folder)
    _install(folder)
    _enabled = folder
    return folder
