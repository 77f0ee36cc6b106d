"""One writer per run folder: `claim(run_dir)` locks RUN_DIR/writer.lock for this process, or says who holds it.

Two mechanisms, so that a lock left by a dead process never needs the user:

- an OS lock (`fcntl.flock`) on the lock file, which ends with the process that holds it, however
  it ends. On a local filesystem, and on NFS mounts with working locks (NFSv4, or NFSv3 with
  lockd: Linux maps flock onto the server's byte-range locks), it alone excludes a second writer;
- an owner record in the same file (host, boot, pid and its start time, since when, and a
  heartbeat rewritten every HEARTBEAT_S seconds), for filesystems whose locks do not reach other
  hosts (NFS mounted with `nolock`, some FUSE or SMB mounts) or do not exist (ENOLCK): a record of
  this machine is live while its pid runs with the recorded start time; a record of another
  host is live while its heartbeat advances (one that stays still for STALE_S is taken over).

Under jax.distributed every process locks its own file (`writer.process<i>.lock` for process
i > 0), so a second launch is refused on every host. The file is removed on release; readers
of the run folder ignore it (`is_lock_file`). Needs neither JAX nor MuJoCo.
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import json
import os
import pathlib
import socket
import sys
import threading
import time
from typing import Any, Optional

LOCK = "writer.lock"
HEARTBEAT_S = 5.0  # how often a holder rewrites its heartbeat
STALE_S = 3 * HEARTBEAT_S  # a record of another host whose heartbeat stays still this long is stale
_BUSY_TRIES = 5  # flock attempts before a held lock counts as held by a writer
# flock errors that mean "this filesystem has no (working) locks", not "someone holds it"
_NO_LOCKS = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}


class Busy(RuntimeError):
    """Another live process holds the lock; the message names it in one line."""

    def __init__(self, path: pathlib.Path, owner: Optional["Owner"]):
        self.path, self.owner = path, owner
        who = owner.describe() if owner else "a process whose owner record is not written yet"
        super().__init__(f"{path.parent} is being written by another run ({who}; lock {path.name}); "
                         "wait for it to end or stop it")


def lock_name(process: int = 0) -> str:
    """The lock file of jax.distributed process `process` (0 for a single-process run)."""
    return LOCK if process == 0 else f"writer.process{process}.lock"


def is_lock_file(name: str) -> bool:
    """True for the lock files of `lock_name`, which readers and the folder checks ignore."""
    return name == LOCK or (name.startswith("writer.process") and name.endswith(".lock"))


# ---------------------------------------------------------------------------------- who we are
def _read(path: str) -> Optional[str]:
    try:
        with open(path) as f:
            return f.read()
    except OSError:
        return None


def _boot_id() -> Optional[str]:
    text = _read("/proc/sys/kernel/random/boot_id")
    return text.strip() if text else None


def _start_ticks(pid: int) -> Optional[int]:
    """When `pid` started (clock ticks since boot, /proc/<pid>/stat field 22), to tell a reused pid."""
    text = _read(f"/proc/{pid}/stat")
    if not text:
        return None
    try:
        return int(text.rsplit(")", 1)[1].split()[19])
    except (IndexError, ValueError):
        return None


@dataclasses.dataclass(frozen=True)
class Owner:
    """The owner record: who holds the lock and since when; `alive` is the last heartbeat."""

    host: str
    pid: int
    since: float
    alive: float
    boot: Optional[str] = None
    start: Optional[int] = None
    process: int = 0

    @classmethod
    def me(cls, process: int) -> "Owner":
        now = round(time.time(), 3)  # as the record stores it, so a record read back equals its holder's
        return cls(socket.gethostname(), os.getpid(), now, now, _boot_id(), _start_ticks(os.getpid()), process)

    @classmethod
    def parse(cls, text: str) -> Optional["Owner"]:
        try:
            d = json.loads(text)
            return cls(str(d["host"]), int(d["pid"]), float(d["since"]), float(d["alive"]), d.get("boot"),
                       d.get("start"), int(d.get("process", 0)))
        except (ValueError, KeyError, TypeError):
            return None  # not written yet, or cut short by a crash: no owner

    def text(self) -> str:
        return json.dumps({**dataclasses.asdict(self), "since": round(self.since, 3), "alive": round(self.alive, 3),
                           "since_text": time.strftime("%Y-%m-%d %H:%M:%S %z", time.localtime(self.since))})

    def describe(self) -> str:
        return f"pid {self.pid} on {self.host}, since {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(self.since))}"

    def same_machine(self) -> bool:
        return self.host == socket.gethostname() and (self.boot is None or self.boot == _boot_id())

    def runs(self) -> bool:
        """On this machine: is the recorded process still running (the same one, not a reused pid)?"""
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            pass  # it exists, under another user
        now = _start_ticks(self.pid)
        return self.start is None or now is None or now == self.start


def read_owner(path: pathlib.Path) -> Optional[Owner]:
    text = _read(str(path))
    return Owner.parse(text) if text else None


# ---------------------------------------------------------------------------------- the lock
class Lock:
    """A held lock on a run folder; `release` (or leaving the `with` block) gives it up."""

    def __init__(self, path: pathlib.Path, fd: int, owner: Owner):
        self.path, self.owner, self._fd = path, owner, fd
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self._size = os.fstat(fd).st_size  # a dead holder's record may be longer than ours
        self._write(owner)

    @property
    def run_dir(self) -> pathlib.Path:
        return self.path.parent

    @property
    def process(self) -> int:
        return self.owner.process

    def _write(self, owner: Owner) -> None:
        """Rewrite the record in place, padded to the last one's length (the file keeps its inode,
        hence the OS lock, and a reader never sees the tail of an older, longer record)."""
        data = owner.text().encode()
        data += b" " * max(0, self._size - len(data) - 1) + b"\n"
        os.pwrite(self._fd, data, 0)
        self._size = len(data)

    def _start_heartbeat(self) -> None:
        self._thread = threading.Thread(target=self._beat, name="opac2-lock-heartbeat", daemon=True)
        self._thread.start()

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                self._write(dataclasses.replace(self.owner, alive=round(time.time(), 3)))
            except OSError:
                pass  # a full or vanished folder: the run itself reports it

    def _close(self, remove: bool) -> None:
        if self._fd < 0:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2 * HEARTBEAT_S)
        if remove:
            try:
                if os.stat(self.path).st_ino == os.fstat(self._fd).st_ino:
                    self.path.unlink()
            except OSError:
                pass  # gone with its folder, or on a read-only one
        os.close(self._fd)
        self._fd = -1

    def release(self) -> None:
        """Stop the heartbeat, remove the lock file (if it is still ours) and drop the OS lock."""
        self._close(remove=True)

    def __enter__(self) -> "Lock":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


def _os_lock(fd: int) -> bool:
    """flock the file: True if held now, False where this filesystem has no working locks;
    BlockingIOError where another process holds it."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        raise
    except OSError as exc:
        if exc.errno in _NO_LOCKS:
            return False
        raise


def _mine(owner: Owner) -> bool:
    return owner.pid == os.getpid() and owner.same_machine()


def _live(path: pathlib.Path, owner: Owner) -> bool:
    """Is the process of `owner` still there? On this machine by its pid and start time; from
    another host by its heartbeat, watched for STALE_S seconds of this clock (clocks of two hosts
    need not agree)."""
    if owner.same_machine():
        return owner.runs()
    print(f"[opac2-jax] {path} names {owner.describe()}: waiting up to {STALE_S:.0f} s for a sign of life",
          file=sys.stderr, flush=True)
    deadline = time.monotonic() + STALE_S
    while time.monotonic() < deadline:
        time.sleep(0.5)
        now = read_owner(path)
        if now != owner:
            return True  # a newer heartbeat, or the record of another claimer
    return False


def _open_locked(path: pathlib.Path) -> tuple[int, bool]:
    """The lock file, opened and flocked: (fd, whether an OS lock is held); Busy if it is held."""
    tries = 0
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            locked = _os_lock(fd)
        except BlockingIOError:
            os.close(fd)
            tries += 1
            if tries < _BUSY_TRIES:  # perhaps only `holder` looking, for a moment
                time.sleep(0.05)
                continue
            raise Busy(path, read_owner(path)) from None
        except BaseException:
            os.close(fd)
            raise
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                return fd, locked
        except FileNotFoundError:
            pass
        os.close(fd)  # the holder released and removed it between our open and our lock: again


def claim(run_dir: pathlib.Path, process: int = 0) -> Lock:
    """Lock `run_dir` (created if missing) for this process; Busy naming the holder if a live one
    holds it, OSError if the folder cannot be written. A lock a dead process left is taken over,
    with one line on stderr."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / lock_name(process)
    fd, locked = _open_locked(path)
    try:
        previous = read_owner(path)
        if previous is not None and not _mine(previous):
            if _live(path, previous):
                raise Busy(path, previous)
            print(f"[opac2-jax] taking over {path}: its holder ({previous.describe()}) no longer runs",
                  file=sys.stderr, flush=True)
        held = Lock(path, fd, Owner.me(process))
    except BaseException:
        os.close(fd)
        raise
    if not locked:  # no OS lock to settle a race between two claimers: the record that stays wins
        time.sleep(0.2)
        now = read_owner(path)
        if now is None or not _mine(now):
            held._close(remove=False)
            raise Busy(path, now)
    held._start_heartbeat()
    return held


def holder(run_dir: pathlib.Path, process: int = 0) -> Optional[Owner]:
    """Who holds `run_dir` now (None: nobody, or a stale record), without taking it or waiting;
    for tools that only want to know (the sweep runner). A record of another host counts as live
    while its heartbeat is younger than STALE_S by this host's clock."""
    path = run_dir / lock_name(process)
    owner = read_owner(path)
    if owner is None:
        return None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
    except BlockingIOError:
        return owner
    except OSError:
        pass  # no working locks here: the record decides
    finally:
        os.close(fd)
    live = owner.runs() if owner.same_machine() else time.time() - owner.alive < STALE_S
    return owner if live else None
