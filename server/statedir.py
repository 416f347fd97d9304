"""The state directory (TEDI_STATE_DIR): one file per live session, and a lock saying whose it is.

    <id>.json          the session's snapshot with its history, id and token (recovery.py)
    <id>.lock          empty; flock(LOCK_EX) held by the replica that owns the session
    .<id>.<random>.tmp  a snapshot being written

A file is replaced whole: written to a temporary file in the same directory, fsynced, renamed
over the old one (os.replace is atomic within a file system) and the directory fsynced, so a
reader sees the previous snapshot or the new one, never a part. The lock is a separate file
because the rename gives `<id>.json` a new inode with every write, and a flock belongs to an
inode. The kernel releases a flock when the process holding it dies, SIGKILL included, so a
lock that can be taken is a session whose replica is gone (or that was never finished).

Removing a session unlinks its files while holding the lock. A replica that opened the lock
file before the unlink may take the lock on the unlinked inode; `lock` checks that the path
still names the inode it locked, and retries otherwise.

Several replicas share one directory, which must be on one machine's file system (flock on
NFS is emulated with POSIX locks, or not at all). It holds session tokens: it is created
private (0700) and files are written 0600.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import tempfile
import time
from pathlib import Path

SESSION_ID = re.compile(r"^(?:[a-z0-9]{1,16}-)?[0-9a-f]{16}$")  # state.new_id's ids
LOCK_TRIES = 3  # the lock file was replaced this many times while opening it: give up for now


class StateDir:
    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(mode=0o700, parents=True, exist_ok=True)

    def json_path(self, session_id: str) -> Path:
        return self.root / f"{session_id}.json"

    def lock_path(self, session_id: str) -> Path:
        return self.root / f"{session_id}.lock"

    def ids(self) -> set[str]:
        """Every session id with a snapshot or a lock file here."""
        out = set()
        for entry in os.scandir(self.root):
            stem, dot, suffix = entry.name.rpartition(".")
            if dot and suffix in ("json", "lock") and SESSION_ID.match(stem):
                out.add(stem)
        return out

    def lock(self, session_id: str) -> int | None:
        """The file descriptor holding the session's lock; None while another process holds
        it. A lock taken clears the temporary files a dead writer left for this session."""
        path = self.lock_path(session_id)
        for _ in range(LOCK_TRIES):
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                return None
            if _same_file(fd, path):
                self._clear_temporaries(session_id)
                return fd
            os.close(fd)  # unlinked (the session removed) while this opened it: again
        return None

    def write(self, session_id: str, data: bytes) -> None:
        """Replace the session's snapshot with `data`, atomically and durably (hold its lock)."""
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=f".{session_id}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as out:
                out.write(data)
                out.flush()
                os.fsync(out.fileno())
            os.replace(tmp, self.json_path(session_id))
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
        self._sync()

    def read(self, session_id: str) -> bytes | None:
        """The session's snapshot; None if it has none."""
        try:
            return self.json_path(session_id).read_bytes()
        except FileNotFoundError:
            return None

    def age_s(self, session_id: str) -> float:
        """Seconds since the session's snapshot was last written."""
        return time.time() - self.json_path(session_id).stat().st_mtime

    def remove(self, session_id: str, fd: int) -> None:
        """Delete the session's files and give up its lock (`fd`, from `lock`)."""
        with contextlib.suppress(FileNotFoundError):
            self.json_path(session_id).unlink()
        self._clear_temporaries(session_id)
        with contextlib.suppress(FileNotFoundError):
            self.lock_path(session_id).unlink()
        os.close(fd)
        self._sync()

    def release(self, fd: int) -> None:
        """Give up a lock, keeping the files (another replica, or this one restarted, may
        continue the session)."""
        os.close(fd)

    def _clear_temporaries(self, session_id: str) -> None:
        for tmp in self.root.glob(f".{session_id}.*.tmp"):
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()

    def _sync(self) -> None:
        """fsync the directory, so that a rename or an unlink survives a power cut."""
        fd = os.open(self.root, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _same_file(fd: int, path: Path) -> bool:
    try:
        st = path.stat()
    except FileNotFoundError:
        return False
    own = os.fstat(fd)
    return (st.st_dev, st.st_ino) == (own.st_dev, own.st_ino)
