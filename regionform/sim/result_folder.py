"""A run folder's results replaced as one set: ``regionform run --out DIR``.

The files ``regionform run`` writes (:data:`RUN_FILES`) are written into a staging folder
next to DIR (``.DIR.staging-<pid>-<random>``), then put in place with one atomic exchange
of the two folders (Linux ``renameat2(RENAME_EXCHANGE)``): a reader, or a run killed at any
moment, sees DIR with either the whole old set or the whole new one, never a mix. The old
results are deleted only once the new set is in place.

Everything else in DIR is the user's and is kept: before the exchange each such file is
hard-linked into the staging folder (nothing is moved, so a kill leaves it where it was),
and it comes out of the exchange in the new DIR. A file of :data:`RUN_FILES` that this run
did not write (figures after ``--no-figures``) goes with the old set: it shows the old
results. A staging folder left by a killed run is removed by the next run into the same DIR.

Where no exchange is possible (another OS or a filesystem without it), DIR is renamed
aside and the staging folder renamed into its place; a run killed between the two renames
leaves the old set aside, and the next run puts it back first. When DIR's parent is not
writable but DIR is, the files are staged inside DIR and renamed one by one (each file is
whole, the set is not).
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import shutil
import stat
import uuid
from pathlib import Path

from ..errors import RegionformError

RUN_FILES = ("result.csv", "summary.json", "snapshots.png", "metrics.png")
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _process_alive(pid: int) -> bool:
    if os.name == "nt":  # signal 0 is CTRL_C_EVENT there: never probe, never call a folder stale
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


class ResultSet:
    """``with ResultSet(DIR) as files: write files.path("result.csv") ...; files.commit()``.

    Leaving the block without :meth:`commit` (an error, an interrupt) removes the staging
    folder and leaves DIR as it was.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.parent = self.folder.parent
        self.staging: Path | None = None
        self._inside = False  # staged inside DIR: its parent is not writable

    # ------------------------------------------------------------------ names
    def _pattern(self, kind: str) -> re.Pattern:
        return re.compile(rf"\.{re.escape(self.folder.name)}\.{kind}-(\d+)-[0-9a-f]+")

    def _stale(self, kind: str) -> list[Path]:
        try:
            entries = list(self.parent.iterdir())
        except OSError:  # no parent yet, or not a folder: nothing stale; mkdir reports the problem
            return []
        found = []
        for entry in entries:
            match = self._pattern(kind).fullmatch(entry.name)
            if match and int(match.group(1)) != os.getpid() and not _process_alive(int(match.group(1))):
                found.append(entry)
        return found

    def recover(self) -> None:
        """Put back an old set left aside by a killed run, then remove stale staging folders."""
        if not self.folder.exists():
            aside = self._stale("replaced")
            if aside:
                latest = max(aside, key=lambda p: p.stat().st_mtime)
                try:
                    os.rename(latest, self.folder)
                except OSError as exc:
                    raise RegionformError(f"cannot put the previous results back from {latest} into "
                                          f"{self.folder}: {exc.strerror or exc}") from None
        for stale in self._stale("staging") + self._stale("replaced"):
            shutil.rmtree(stale, ignore_errors=True)

    # ------------------------------------------------------------ staging
    def __enter__(self) -> "ResultSet":
        self.recover()
        if self.folder.exists() and not self.folder.is_dir():
            raise RegionformError(f"cannot write to {self.folder}: not a folder")
        name = f".{self.folder.name}.staging-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        try:
            try:
                os.mkdir(self.parent / name)
            except FileNotFoundError:
                self.parent.mkdir(parents=True, exist_ok=True)
                os.mkdir(self.parent / name)
            self.staging = self.parent / name
        except PermissionError as exc:
            if not (self.folder.is_dir() and os.access(self.folder, os.W_OK | os.X_OK)):
                raise RegionformError(f"cannot write to {self.parent}: {exc.strerror}") from None
            self.staging, self._inside = self.folder / name, True
            os.mkdir(self.staging)
        except OSError as exc:
            raise RegionformError(f"cannot write to {self.parent}: {exc.strerror or exc}") from None
        return self

    def path(self, name: str) -> Path:
        """Where to write ``name`` (one of :data:`RUN_FILES`) for this set."""
        if name not in RUN_FILES:
            raise ValueError(f"{name} is not one of the run's files {RUN_FILES}")
        return self.staging / name

    def __exit__(self, exc_type, exc, tb):
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
        if isinstance(exc, RegionformError) and self.staging is not None:
            # name the file the user asked for, not the staging folder it was written in
            raise RegionformError(str(exc).replace(str(self.staging), str(self.folder))) from None
        return False

    # ------------------------------------------------------------ commit
    def commit(self) -> None:
        """Put the staged files in place of DIR's old set, keeping every other file of DIR."""
        try:
            if self._inside:
                self._commit_file_by_file()
            elif not self.folder.exists():
                os.rename(self.staging, self.folder)
                self.staging = None
            else:
                self._commit_exchange()
        except OSError as exc:
            raise RegionformError(f"cannot replace the results in {self.folder}: {exc.strerror or exc}") from None

    def _commit_exchange(self) -> None:
        os.chmod(self.staging, stat.S_IMODE(self.folder.stat().st_mode))  # DIR keeps its permissions
        for entry in self.folder.iterdir():
            if entry.name not in RUN_FILES:
                _link_tree(entry, self.staging / entry.name)
        if _exchange(self.staging, self.folder):
            old = self.staging  # after the exchange the staging name holds the old set
        else:
            old = self.parent / self.staging.name.replace(".staging-", ".replaced-", 1)
            os.rename(self.folder, old)
            os.rename(self.staging, self.folder)
        self.staging = None
        for entry in old.iterdir():  # a file the user added to DIR while the set was staged
            if entry.name not in RUN_FILES and not os.path.lexists(self.folder / entry.name):
                os.rename(entry, self.folder / entry.name)
        shutil.rmtree(old, ignore_errors=True)

    def _commit_file_by_file(self) -> None:
        written = {p.name for p in self.staging.iterdir()}
        for name in RUN_FILES:  # summary.json after result.csv: a summary never announces a missing CSV
            if name in written:
                os.replace(self.staging / name, self.folder / name)
            elif (self.folder / name).exists():
                os.unlink(self.folder / name)
        shutil.rmtree(self.staging, ignore_errors=True)
        self.staging = None


def _exchange(a: Path, b: Path) -> bool:
    """Swap two folders atomically; False when this system cannot (the caller renames instead)."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint)
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def _link_tree(source: Path, target: Path) -> None:
    """``target`` holds ``source``'s content as hard links (copies where links are refused)."""

    def link(src, dst):
        try:
            os.link(src, dst, follow_symlinks=False)
        except OSError:
            shutil.copy2(src, dst, follow_symlinks=False)

    if source.is_symlink():
        os.symlink(os.readlink(source), target)
    elif source.is_dir():
        shutil.copytree(source, target, symlinks=True, copy_function=link)
    else:
        link(source, target)
