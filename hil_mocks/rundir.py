"""A simulation's own temp directory, named after its process so that a dead one can be told and swept.

A twin publishes paths a user copies into other programs: the stable serial link
``tunnelbot-sim-…/ttyTB0 → /dev/pts/N`` and the ground-truth file. A process that is SIGKILLed
cannot remove them, and the kernel hands ``/dev/pts/N`` to the next pty it makes: the next
simulation's, so the dead one's link would silently open the live one. Each run therefore keeps
its files in ``<tmp>/tunnelbot-sim-<pid>-<start>-<random>/``, where ``start`` is the process's
start time in clock ticks since boot (``/proc/<pid>/stat``), which tells a reused pid apart.
While the run lives it holds an advisory lock (``flock``) on the directory, which the kernel drops
when the process dies however it dies.

Every new run sweeps first (:func:`remove_stale`): a directory is stale when its named process
is gone (or is another process under a reused pid) *and* its lock is free. The pid alone could
be wrong across pid namespaces sharing one ``/tmp``; the lock alone has a gap between
``mkdtemp`` and ``flock``; together they remove only the dead.
"""

from __future__ import annotations

import fcntl
import logging
import os
import re
import shutil
import tempfile
from pathlib import Path

__all__ = ["PREFIX", "RunDir", "remove_stale"]

log = logging.getLogger(__name__)

PREFIX = "tunnelbot-sim-"
_NAME = re.compile(rf"^{re.escape(PREFIX)}(\d+)-(\d+)-[A-Za-z0-9_]+$")


def _start_ticks(pid: int) -> int | None:
    """The start time of process ``pid`` (clock ticks since boot), or None when there is no such process."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except FileNotFoundError:
        return None
    except OSError:  # no /proc here: fall back to asking the kernel whether the pid exists
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return 0
    # field 22; the command name (field 2) is in parentheses and may itself contain spaces or ')'
    fields = stat[stat.rindex(b")") + 2 :].split()
    return int(fields[19])


def _alive(pid: int, start: int) -> bool:
    ticks = _start_ticks(pid)
    return ticks is not None and (ticks == start or ticks == 0 or start == 0)


def _lock(path: Path) -> int | None:
    """An fd holding an exclusive lock on directory ``path``, or None when another process holds it."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def remove_stale(base: str | os.PathLike[str] | None = None) -> list[Path]:
    """Remove the run directories of simulations that died without cleaning up; returns what was removed."""
    root = Path(base) if base is not None else Path(tempfile.gettempdir())
    removed = []
    try:
        names = [e.name for e in os.scandir(root) if e.name.startswith(PREFIX)]
    except OSError:
        return removed
    me = os.getpid()
    for name in names:
        match = _NAME.match(name)
        if match is None:
            continue
        pid, start = int(match.group(1)), int(match.group(2))
        if pid == me or _alive(pid, start):
            continue
        path = root / name
        fd = _lock(path)
        if fd is None:  # held (a live process in another pid namespace), or not ours to open
            continue
        try:
            shutil.rmtree(path)
            removed.append(path)
            log.info("removed the run directory of dead simulation pid %d: %s", pid, path)
        except OSError as err:  # another user's, in a sticky /tmp
            log.debug("could not remove stale %s: %s", path, err)
        finally:
            os.close(fd)
    return removed


class RunDir:
    """This process's run directory, made after sweeping the dead ones; :meth:`close` removes it."""

    def __init__(self, base: str | os.PathLike[str] | None = None) -> None:
        remove_stale(base)
        pid = os.getpid()
        start = _start_ticks(pid) or 0
        self.path = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{pid}-{start}-", dir=base))
        self._fd = _lock(self.path)

    def close(self) -> None:
        """Remove the directory and everything in it (idempotent)."""
        shutil.rmtree(self.path, ignore_errors=True)
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunDir:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
