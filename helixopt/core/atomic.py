"""Files and folders written whole or not at all: the one atomic-write layer of helixopt.

Every file helixopt writes for a user goes through this module, so a run that is killed,
crashes or loses a race never leaves a half-written file or folder, and never destroys the
previous output before the new one is complete.

Files
    :func:`atomic_path` yields a temporary path in the target's folder (``.NAME.<random>.partial``
    with the target's suffix, created with ``O_EXCL`` so two writers never share it); the
    caller writes it; on success its data are flushed to disk (``fsync``) and it is renamed
    over the target with :func:`os.replace`, which POSIX and Windows make atomic on one
    filesystem. A reader sees the old file or the new one, never a mix or nothing; of two
    concurrent writers the last rename wins, cleanly. :func:`write_bytes_atomic` and
    :func:`write_text_atomic` are the usual cases. On an error the temporary file is removed.

Folders
    :func:`replace_folder` yields a new, empty, uniquely named folder beside the target
    (``.NAME.helixopt-new-<random>``, same parent, so renames stay on one filesystem); the
    caller fills it; on success the new folder *becomes* the target in one step and the old
    contents are removed only afterwards:

    1. On Linux, ``renameat2(RENAME_EXCHANGE)`` swaps the two folders atomically: at every
       instant the target path names a complete folder (the old one or the new one), so a
       reader never finds it missing and a killed run leaves the whole old output or the whole
       new one. The old folder, now at the temporary name, is then deleted.
    2. Where the kernel or filesystem lacks the exchange (macOS, some network filesystems) the
       swap is: rename the old folder to a unique backup name, rename the new one into place,
       delete the backup. The target is missing for the microseconds between the two renames:
       readers retry once (see :func:`helixopt.runtime.bundle.load_bundle`), and a run killed
       exactly then leaves both complete folders under their hidden names (nothing is lost;
       the next write into the target proceeds as for a new folder).

    Concurrent writers never collide: each has its own temporary folder, and each swap is one
    atomic step, so the last writer to swap wins and the other's output is removed whole. The
    target's ``owned`` entry names guard a user's other files: a target that holds anything
    else is refused with :class:`~helixopt.core.exceptions.ConfigError` (helixopt replaces the
    whole folder, so it must own all of it). Replacing the current working directory or one of
    its parents is refused too. A symlinked target is replaced at the folder it points to.

A run killed before the swap leaves its hidden temporary file or folder behind (harmless,
never read; delete ``.*.partial*`` and ``.*.helixopt-new-*`` at leisure).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import secrets
import shutil
import stat
import sys
from collections.abc import Callable, Collection, Iterator
from pathlib import Path

from helixopt.core.exceptions import ConfigError

__all__ = [
    "atomic_path",
    "write_bytes_atomic",
    "write_text_atomic",
    "replace_folder",
    "swap_folder",
    "check_replaceable",
    "exchange_supported",
]

#: Attempts of a folder swap that lost a race with another writer before giving up.
_SWAP_ATTEMPTS = 16

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
_UNSUPPORTED = {errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EXDEV}


# ------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------
def _unique_file(path: Path) -> tuple[Path, int]:
    """A new file ``.NAME.<random>.partial<suffix>`` beside ``path``, opened with ``O_EXCL``."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.partial{path.suffix}")
        try:
            return tmp, os.open(tmp, flags, 0o666)
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_BINARY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    if os.name != "posix":  # pragma: no cover - Windows has no directory fsync
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some filesystems refuse a directory fsync
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A unique temporary path to write; renamed over ``path`` when the block succeeds.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to (re)write; its folder must exist.

    Yields
    ------
    pathlib.Path
        ``.NAME.<random>.partial<suffix>`` in ``path``'s folder (empty, with the target's
        suffix, so writers that choose a format by suffix work unchanged).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "a.txt") as tmp:
    ...     _ = tmp.write_text("whole")
    >>> (d / "a.txt").read_text(), sorted(p.name for p in d.iterdir())
    ('whole', ['a.txt'])
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise ConfigError(f"{path}: its folder {path.parent} does not exist")
    tmp, fd = _unique_file(path)
    os.close(fd)
    try:
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    _fsync_dir(path.parent)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`); return ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(bytes(data))
    return path


def write_text_atomic(path: str | Path, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`); return ``path``."""
    return write_bytes_atomic(path, text.encode(encoding))


# ------------------------------------------------------------------------------------------------
# Folders
# ------------------------------------------------------------------------------------------------
def _renameat2() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # pragma: no cover - glibc < 2.28
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _renameat2()


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically; ``False`` where the system cannot (then nothing moved)."""
    if _RENAMEAT2 is None:
        return False
    ok = _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if ok == 0:
        return True
    err = ctypes.get_errno()
    if err in _UNSUPPORTED:
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def exchange_supported(folder: str | Path) -> bool:
    """Whether folders in ``folder`` are swapped atomically (``renameat2(RENAME_EXCHANGE)``)."""
    folder = Path(folder)
    a, b = _new_folder(folder / "x"), _new_folder(folder / "y")
    try:
        return _exchange(a, b)
    finally:
        shutil.rmtree(a, ignore_errors=True)
        shutil.rmtree(b, ignore_errors=True)


def _new_folder(target: Path, tag: str = "new") -> Path:
    """A new empty folder ``.NAME.helixopt-<tag>-<random>`` beside ``target`` (umask applies)."""
    while True:
        p = target.with_name(f".{target.name}.helixopt-{tag}-{secrets.token_hex(6)}")
        try:
            p.mkdir(mode=0o777)
            return p
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue


def _resolve_target(path: str | Path) -> Path:
    target = Path(os.path.realpath(os.path.abspath(path)))
    cwd = Path.cwd().resolve()
    if cwd == target or target in cwd.parents:
        raise ConfigError(
            f"{path}: helixopt replaces its output folder whole and will not replace the "
            "current working directory or one of its parents; give a subfolder"
        )
    if target.exists() and not target.is_dir():
        raise ConfigError(f"{path}: exists and is not a folder; remove it or choose another")
    return target


def _check_owned(target: Path, owned: Collection[str] | None, shown: str) -> None:
    if owned is None or not target.is_dir():
        return
    foreign = sorted(set(os.listdir(target)) - set(owned))
    if foreign:
        raise ConfigError(
            f"{shown}: holds {foreign}, which helixopt did not write; helixopt replaces this "
            f"folder whole (it writes only {sorted(owned)}): move those files or choose "
            "another output folder"
        )


def check_replaceable(path: str | Path, *, owned: Collection[str] | None = None) -> Path:
    """Refuse now a folder that :func:`replace_folder` would refuse; return it resolved.

    For callers that compute long before they write: a foreign file in ``path``, ``path``
    being the working directory (or a parent of it) or a file are found before the work.

    Raises
    ------
    ConfigError
        As :func:`replace_folder`.
    """
    target = _resolve_target(path)
    _check_owned(target, owned, str(path))
    return target


def swap_folder(
    new: str | Path, target: str | Path, *, owned: Collection[str] | None = None
) -> Path:
    """Make the complete folder ``new`` the folder ``target``; delete the old one afterwards.

    Parameters
    ----------
    new : str or pathlib.Path
        A complete folder beside ``target`` (same filesystem), e.g. from :func:`replace_folder`.
    target : str or pathlib.Path
        The folder to replace (or create).
    owned : collection of str, optional
        The entry names helixopt may replace in ``target``; anything else there is refused.

    Returns
    -------
    pathlib.Path
        The (resolved) target.
    """
    new, shown = Path(new), str(target)
    target = _resolve_target(target)
    for _ in range(_SWAP_ATTEMPTS):
        if not target.exists():
            try:
                os.rename(new, target)  # replaces an empty folder, fails on a non-empty one
            except OSError as exc:
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
                continue  # another writer's output arrived first: swap with it
            _fsync_dir(target.parent)
            return target
        _check_owned(target, owned, shown)
        with contextlib.suppress(FileNotFoundError):
            os.chmod(new, stat.S_IMODE(os.stat(target).st_mode))  # keep the folder's mode
        try:
            swapped = _exchange(new, target)
        except FileNotFoundError:
            continue  # the target vanished (another writer mid-swap): try again
        if swapped:
            shutil.rmtree(new)  # the old contents, now under the temporary name
            _fsync_dir(target.parent)
            return target
        if _swap_by_renames(new, target):
            return target
    raise ConfigError(
        f"{shown}: could not replace the folder after {_SWAP_ATTEMPTS} attempts (other writers "
        "keep replacing it); try again"
    )


def _swap_by_renames(new: Path, target: Path) -> bool:
    """Old → unique backup, new → target, delete the backup; ``False`` if a race was lost."""
    backup = _new_folder(target, "old")
    try:
        try:
            os.rename(target, backup)  # over the empty backup folder
        except FileNotFoundError:
            return False
        try:
            os.rename(new, target)
        except OSError as exc:
            if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
            return False
        _fsync_dir(target.parent)
        return True
    finally:
        shutil.rmtree(backup, ignore_errors=True)


@contextlib.contextmanager
def replace_folder(path: str | Path, *, owned: Collection[str] | None = None) -> Iterator[Path]:
    """A new empty folder to fill; it replaces ``path`` whole when the block succeeds.

    Parameters
    ----------
    path : str or pathlib.Path
        The output folder (created with its parents if need be).
    owned : collection of str, optional
        The entry names helixopt writes into ``path``; a ``path`` holding anything else is
        refused (checked before the block runs and again at the swap).

    Yields
    ------
    pathlib.Path
        The new folder (beside ``path``); on an error in the block it is deleted and ``path``
        is left as it was.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp()) / "out"
    >>> with replace_folder(d, owned={"a.txt"}) as tmp:
    ...     _ = (tmp / "a.txt").write_text("new")
    >>> (d / "a.txt").read_text()
    'new'
    """
    shown = str(path)
    target = _resolve_target(path)
    _check_owned(target, owned, shown)
    target.parent.mkdir(parents=True, exist_ok=True)
    new = _new_folder(target)
    try:
        yield new
        for root, _dirs, files in os.walk(new):
            for name in files:
                _fsync_file(Path(root) / name)
        swap_folder(new, target, owned=owned)
    except BaseException:
        shutil.rmtree(new, ignore_errors=True)
        raise
