"""
Directories written whole or not at all: built in a hidden staging directory, then moved.

An output directory (a bag, the demo's results) is built in ``.NAME.partial-PID-XXXXXXXX``
(a random suffix, so that writers in one process do not collide) beside its target, on the
same file system, and moved into place by one rename when it is complete; on
any failure it is removed.  Without ``overwrite`` the move first claims the target with
``os.mkdir``, which fails when anything exists there (also what another run created after
this one checked), and then renames the finished directory over the empty claimed one, which
``rename(2)`` does atomically.  So of two concurrent runs to one output exactly one wins and
the other fails with :class:`OutputExistsError`, leaving nothing behind.  SIGINT and SIGTERM
are held back (and delivered afterwards) while the move and the clean-up run, so that a
signal cannot leave a half-moved or half-removed directory.

Single files (a calibrated robot file, its plot) are written the same way: to a hidden
``.NAME.partial-PID-XXXXXXXX`` beside the target (:func:`create_file`), synced, then linked to
the target name, which fails when anything exists there, or renamed over it with
``overwrite`` (:func:`place_file`).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
from pathlib import Path
from typing import Iterator

DEFERRED_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


class OutputExistsError(FileExistsError):
    """The target appeared while the output was being written (another run wrote it)."""


def create(target: Path) -> Path:
    """Create and return a new hidden staging directory beside ``target``."""
    staging = target.parent / f'.{target.name}.partial-{os.getpid()}-{secrets.token_hex(4)}'
    staging.mkdir()
    return staging


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back during the block; they are delivered when it ends."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, DEFERRED_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def place(staging: Path, target: Path, overwrite: bool) -> None:
    """
    Move the finished ``staging`` directory to ``target``.

    Without ``overwrite`` the target is claimed first (see the module docstring); with it an
    existing target is replaced only at the last step (moved aside, then removed).

    Raises
    ------
    OutputExistsError
        ``target`` exists and ``overwrite`` is false; ``staging`` is left to the caller.

    """
    with signals_deferred():
        if not overwrite:
            try:
                os.mkdir(target)
            except FileExistsError:
                raise OutputExistsError(f'{target}: output exists (another run wrote it while '
                                        'this one ran)') from None
            try:
                os.replace(staging, target)
            except BaseException:
                os.rmdir(target)
                raise
        elif os.path.lexists(target):
            trash = target.parent / f'.{target.name}.old-{os.getpid()}'
            os.replace(target, trash)
            os.replace(staging, target)
            if trash.is_dir() and not trash.is_symlink():
                shutil.rmtree(trash, ignore_errors=True)
            else:
                trash.unlink()
        else:
            os.replace(staging, target)


def discard(staging: Path) -> None:
    """Remove ``staging`` and everything in it, if it exists (signals held back meanwhile)."""
    with signals_deferred():
        shutil.rmtree(staging, ignore_errors=True)


def create_file(target: Path) -> Path:
    """Create and return a new, empty hidden staging file beside ``target``."""
    staging = target.parent / f'.{target.name}.partial-{os.getpid()}-{secrets.token_hex(4)}'
    os.close(os.open(staging, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
    return staging


def write_file(staging: Path, data: bytes) -> None:
    """Write ``data`` to the staging file and sync it to disk before it is placed."""
    with open(staging, 'wb') as stream:
        stream.write(data)
        stream.flush()
        os.fsync(stream.fileno())


def place_file(staging: Path, target: Path, overwrite: bool) -> None:
    """
    Move the finished ``staging`` file to ``target``.

    Without ``overwrite`` the file is hard-linked to the target name (which fails if anything
    is there, atomically) and its staging name removed; a file system without hard links gets
    the target claimed by an exclusive create and then replaced. With ``overwrite`` it is
    renamed over the target.

    Raises
    ------
    OutputExistsError
        ``target`` exists and ``overwrite`` is false; ``staging`` is left to the caller.

    """
    with signals_deferred():
        if overwrite:
            os.replace(staging, target)
            return
        try:
            os.link(staging, target)
        except FileExistsError:
            raise OutputExistsError(f'{target}: output exists (another run wrote it while '
                                    'this one ran)') from None
        except OSError:
            try:
                os.close(os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
            except FileExistsError:
                raise OutputExistsError(f'{target}: output exists (another run wrote it '
                                        'while this one ran)') from None
            os.replace(staging, target)
            return
        os.unlink(staging)


def discard_file(staging: Path) -> None:
    """Remove the staging file if it exists (signals held back meanwhile)."""
    with signals_deferred():
        with contextlib.suppress(FileNotFoundError):
            os.unlink(staging)
