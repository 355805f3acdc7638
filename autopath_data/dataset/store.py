"""Where a store lives, its manifest markers, store ownership and the one-writer lease.

``Location`` reads and writes the small objects beside the arrays (markers, the lease) for a
local path or any fsspec URL; ``open_group`` opens the root group of one of our stores;
``read_markers`` lists the manifest markers that make a shard or a world complete, and
``digest`` is the SHA-256 they record for each array's rows.

Rules, the same for a plain path and for any fsspec URL (``local://``, ``memory://``,
``s3://`` ...):

- a fresh store is made only where nothing is, or in an empty folder;
- ``--overwrite`` and ``--resume`` act only on a store this toolkit made (a ``zarr.json``
  whose attributes hold our root metadata); anything else is refused and left as it was;
- one writer at a time: a run holds a lease, the object ``autopath.lock`` at the store's
  root, holding the run's id, a token for this invocation, the host, the pid and a heartbeat
  (seconds since the epoch, refreshed every ``HEARTBEAT_S`` by a thread of the driver). A
  second run on a held store is refused naming the holder. A lease is *stale* when its holder
  is a process of this host that no longer runs, or its heartbeat is older than ``STALE_S``;
  only a stale lease can be broken, and only when asked (``--break-lease``).

Workers check the lease (``verify_lease``) before they write a shard and again before its
marker, so a run whose lease was broken stops writing instead of mixing two runs.

Creating the lease is atomic on local disks (written whole to a temp file, then hard-linked
into place, which fails when a lease exists; ``O_CREAT | O_EXCL`` where there are no hard
links) and on fsspec stores that support exclusive creation (mode ``"xb"``: local, memory);
elsewhere it is written and read back, which narrows but cannot close the window between two
writers starting together. A lease found unreadable is read again for up to
``LEASE_SETTLE_S`` before it is judged (a writer may be filling it), and an unreadable one
is still a lock.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import threading
import time
import uuid
import warnings
from dataclasses import asdict, dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.errors import DatasetError
from autopath_data.fields import ATTR_KEY, check_version

LEASE_KEY = "autopath.lock"
HEARTBEAT_S = 5.0
STALE_S = 60.0
# How long a run looks again at an unreadable lease before judging it (s): longer than any
# writer takes between creating a lease and filling it where creation is not atomic.
LEASE_SETTLE_S = 1.0
# The run id read_lease gives a lease it cannot parse (real ids are 32 hex digits).
UNREADABLE = "unreadable"
MANIFEST = "manifest"


# ------------------------------------------------------------------ locations
def _is_url(p: str) -> bool:
    return "://" in p and not p.startswith("file://")


@dataclass
class Location:
    """Where a store lives, and how to read/write the small manifest files beside the arrays."""

    url: str

    def __post_init__(self) -> None:
        self.url = str(self.url)
        if self.url.startswith("file://"):
            self.url = self.url[len("file://") :]
        self.remote = _is_url(self.url)
        if self.remote:
            import fsspec

            self.fs, self.root = fsspec.core.url_to_fs(self.url)
            self.root = self.root.rstrip("/")
        else:
            self.url = os.path.abspath(self.url)
            self.fs, self.root = None, self.url

    def zarr_store(self, read_only: bool):
        import zarr.storage

        if self.remote:
            return zarr.storage.FsspecStore.from_url(self.url, read_only=read_only)
        return zarr.storage.LocalStore(self.url, read_only=read_only)

    def exists(self, key: str = "") -> bool:
        p = f"{self.root}/{key}" if key else self.root
        return self.fs.exists(p) if self.remote else os.path.exists(p)

    def put(self, key: str, data: bytes) -> None:
        """Write ``key`` atomically: temp file + rename locally, a single PUT remotely."""
        if self.remote:
            self.fs.pipe(f"{self.root}/{key}", data)
            return
        dst = Path(self.root, key)
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(f".{dst.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        _write_synced(tmp, data)
        os.replace(tmp, dst)

    def get(self, key: str) -> bytes | None:
        try:
            if self.remote:
                return self.fs.cat(f"{self.root}/{key}")
            return Path(self.root, key).read_bytes()
        except (FileNotFoundError, NotADirectoryError, IsADirectoryError, KeyError):
            return None

    def delete(self, key: str) -> None:
        try:
            if self.remote:
                self.fs.rm(f"{self.root}/{key}")
            else:
                os.remove(Path(self.root, key))
        except FileNotFoundError:
            pass

    def list(self, prefix: str) -> list[str]:
        """Names (not paths) of the objects directly under ``prefix``."""
        try:
            if self.remote:
                return sorted(
                    p.rstrip("/").rsplit("/", 1)[-1]
                    for p in self.fs.ls(f"{self.root}/{prefix}", detail=False)
                )
            return sorted(os.listdir(Path(self.root, prefix)))
        except FileNotFoundError:
            return []

    def size_bytes(self) -> int:
        if self.remote:
            return int(sum(self.fs.du(self.root, total=False).values())) if self.exists() else 0
        total = 0
        for dirpath, _, files in os.walk(self.root):
            total += sum(os.path.getsize(os.path.join(dirpath, f)) for f in files)
        return total


def open_group(loc: Location, mode: str = "r"):
    """Open the root zarr group and check it is an AutoPath store of our major version."""
    import zarr

    if not loc.exists("zarr.json"):
        raise DatasetError(f"{loc.url}: not a zarr v3 store (no zarr.json)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            g = zarr.open_group(
                store=loc.zarr_store(read_only=mode == "r"),
                mode=mode,
                use_consolidated=False if mode != "r" else None,
            )
        except Exception as e:  # zarr raises several types for foreign stores
            raise DatasetError(f"{loc.url}: cannot open as zarr group: {e}") from e
    meta = g.attrs.asdict().get(ATTR_KEY)
    check_version(meta, f"{loc.url}/zarr.json")
    return g, meta


# ------------------------------------------------------------------ markers
def shard_key(i: int) -> str:
    return f"{MANIFEST}/shard-{i:06d}.json"


def world_key(i: int) -> str:
    return f"{MANIFEST}/world-{i:06d}.json"


def digest(a: np.ndarray) -> str:
    """SHA-256 (hex) of an array's C-order little-endian bytes, its dtype and shape."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def read_markers(loc: Location, kind: str, n: int | None = None) -> dict[int, dict[str, Any]]:
    """Manifest markers ``{index: marker}`` of ``kind`` 'shard' or 'world'.

    Sized by the files listed under ``manifest/``, never by a count. Never raises on a bad
    marker: one that is not a JSON object, whose ``index`` is not an int in ``[0, n)`` (``n``:
    the layout's count, when given) or does not match its file name, is not complete.
    """
    out: dict[int, dict[str, Any]] = {}
    prefix = f"{kind}-"
    for name in loc.list(MANIFEST):
        if not (name.startswith(prefix) and name.endswith(".json")):
            continue
        try:
            m = json.loads(loc.get(f"{MANIFEST}/{name}"))
        except (OSError, TypeError, ValueError, RecursionError):
            continue  # unreadable marker = not complete
        i = m.get("index") if isinstance(m, dict) else None
        if not isinstance(i, int) or isinstance(i, bool) or i < 0 or (n is not None and i >= n):
            continue
        if name != f"{kind}-{i:06d}.json":  # a garbled index naming another shard
            continue
        out[i] = m
    return out


# ------------------------------------------------------------------ ownership


class StoreState(StrEnum):
    ABSENT = "absent"  # nothing at the location
    EMPTY = "empty"  # an empty folder / prefix (a lease of ours may be there)
    OURS = "ours"  # a store this toolkit made
    FOREIGN = "foreign"  # anything else: never written to, never deleted
    FILE = "file"  # a plain file


def new_id() -> str:
    return uuid.uuid4().hex


def _write_synced(path, data: bytes, mode: str = "wb") -> None:
    """Write ``data`` to the local file ``path`` and fsync it (mode ``"xb"``: only if absent)."""
    with open(path, mode) as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def is_lease_object(name: str) -> bool:
    """The lease, or a lease being created (its temp file, see ``_create_exclusive``)."""
    return name == LEASE_KEY or (name.startswith(f".{LEASE_KEY}.") and name.endswith(".tmp"))


def store_state(loc: Location) -> StoreState:
    """What is at ``loc``."""
    if loc.remote:
        fs = loc.fs
        if not fs.exists(loc.root) and not fs.exists(f"{loc.root}/zarr.json"):
            return StoreState.ABSENT
        if fs.isfile(loc.root):
            return StoreState.FILE
    else:
        if not os.path.lexists(loc.root):
            return StoreState.ABSENT
        if not os.path.isdir(loc.root):
            return StoreState.FILE
    names = [n for n in loc.list("") if not is_lease_object(n)]
    if not names:
        return StoreState.EMPTY
    raw = loc.get("zarr.json")
    if raw is None:
        return StoreState.FOREIGN
    try:
        attrs = json.loads(raw).get("attributes", {})
    except (ValueError, AttributeError):
        return StoreState.FOREIGN
    meta = attrs.get(ATTR_KEY) if isinstance(attrs, dict) else None
    return StoreState.OURS if isinstance(meta, dict) and "format" in meta else StoreState.FOREIGN


def describe(loc, state: StoreState) -> str:
    return {
        StoreState.FOREIGN: f"{loc.url}: exists and is not an AutoPath dataset; leaving it alone",
        StoreState.FILE: f"{loc.url}: exists and is a file, not a dataset folder",
    }.get(state, f"{loc.url}: {state}")


def clear_store(loc) -> None:
    """Delete every object of our store except the lease (the caller holds it)."""
    if store_state(loc) not in (StoreState.OURS, StoreState.EMPTY):
        raise DatasetError(describe(loc, store_state(loc)))
    # zarr.json first: an interrupted clear leaves a folder that is no longer "ours" but holds
    # only our files; a later run refuses it rather than reading half a store.
    loc.delete("zarr.json")
    for name in loc.list(""):
        if is_lease_object(name):
            continue
        p = f"{loc.root}/{name}"
        if loc.remote:
            loc.fs.rm(p, recursive=True)
        elif os.path.isdir(p) and not os.path.islink(p):
            import shutil

            shutil.rmtree(p)
        else:
            os.remove(p)


# ------------------------------------------------------------------ the lease
@dataclass(frozen=True)
class LeaseInfo:
    """The content of ``autopath.lock``."""

    run_id: str
    token: str
    host: str
    pid: int
    started: float
    heartbeat: float

    def age(self, now: float | None = None) -> float:
        return (time.time() if now is None else now) - self.heartbeat

    def stale_reason(self, stale_after: float = STALE_S) -> str | None:
        """Why the lease is stale, or None while its holder may still be running."""
        if self.host == socket.gethostname() and not _pid_alive(self.pid):
            return f"pid {self.pid} no longer runs on this host"
        if self.age() > stale_after:
            return f"no heartbeat for {self.age():.0f} s"
        return None

    def holder(self) -> str:
        return (
            f"run {self.run_id[:12]} (host {self.host}, pid {self.pid}, "
            f"heartbeat {max(self.age(), 0.0):.0f} s ago)"
        )


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def read_lease(loc) -> LeaseInfo | None:
    raw = loc.get(LEASE_KEY)
    if raw is None:
        return None
    try:
        d = json.loads(raw)
        return LeaseInfo(
            run_id=str(d["run_id"]),
            token=str(d["token"]),
            host=str(d["host"]),
            pid=int(d["pid"]),
            started=float(d["started"]),
            heartbeat=float(d["heartbeat"]),
        )
    except (ValueError, KeyError, TypeError):
        # An unreadable lock is still a lock: never assume nobody holds it.
        return LeaseInfo(UNREADABLE, "?", "?", -1, 0.0, 0.0)


def read_lease_settled(loc, wait: float = LEASE_SETTLE_S) -> LeaseInfo | None:
    """:func:`read_lease`, looking again for up to ``wait`` s while the lease is unreadable: a
    writer on a filesystem without atomic creation may be between creating and filling it.
    Still unreadable after that, it is a lock nobody can vouch for (see ``read_lease``)."""
    held = read_lease(loc)
    end = time.monotonic() + wait
    while held is not None and held.run_id == UNREADABLE and time.monotonic() < end:
        time.sleep(0.05)
        held = read_lease(loc)
    return held


def in_use(loc, held: LeaseInfo) -> str:
    return f"{loc.url}: in use by {held.holder()}; one writer at a time (wait for it or stop it)"


def _create_exclusive(loc, data: bytes) -> bool:
    """Create the lease object only if absent; False if it exists."""
    if not loc.remote:
        Path(loc.root).mkdir(parents=True, exist_ok=True)
        dst = os.path.join(loc.root, LEASE_KEY)
        # Written whole to a temp file, then hard-linked into place: the link fails when the
        # lease exists, and a reader never sees it empty or half written (an O_EXCL create
        # is visible before its content: a racing run read an empty lease as a stale one).
        tmp = os.path.join(loc.root, f".{LEASE_KEY}.{os.getpid()}.{threading.get_ident()}.tmp")
        _write_synced(tmp, data)
        try:
            os.link(tmp, dst)
            return True
        except FileExistsError:
            return False
        except OSError:  # no hard links on this filesystem: exclusive create ("x"), then write
            try:
                _write_synced(dst, data, "xb")
            except FileExistsError:
                return False
            return True
        finally:
            os.remove(tmp)
    path = f"{loc.root}/{LEASE_KEY}"
    try:
        loc.fs.makedirs(loc.root, exist_ok=True)
    except (OSError, NotImplementedError):
        pass
    try:
        with loc.fs.open(path, "xb") as f:
            f.write(data)
        return True
    except FileExistsError:
        return False
    except (ValueError, NotImplementedError, TypeError):
        pass  # no exclusive create on this filesystem: write, then read back
    if loc.fs.exists(path):
        return False
    loc.fs.pipe(path, data)
    time.sleep(0.2)
    return loc.get(LEASE_KEY) == data


class Lease:
    """A held lease on a store; ``release()`` (or the context manager) gives it back.

    ``Lease.acquire(loc, run_id)`` raises ``DatasetError`` naming the holder when another run
    holds the store; ``break_stale=True`` takes over a stale lease (never a live one).
    """

    def __init__(self, loc, info: LeaseInfo):
        self.location, self.info = loc, info
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def token(self) -> str:
        return self.info.token

    @classmethod
    def acquire(
        cls, loc, run_id: str, break_stale: bool = False, stale_after: float = STALE_S
    ) -> Lease:
        now = time.time()
        info = LeaseInfo(run_id, new_id(), socket.gethostname(), os.getpid(), now, now)
        data = json.dumps(asdict(info)).encode()
        for _ in range(2):
            try:
                if _create_exclusive(loc, data):
                    return cls(loc, info)
            except OSError as e:
                raise DatasetError(f"{loc.url}: cannot create the lease: {e}") from None
            held = read_lease_settled(loc)
            if held is None:
                continue  # released between our two looks
            why = held.stale_reason(stale_after)
            if why is None:
                raise DatasetError(in_use(loc, held))
            if not break_stale:
                raise DatasetError(
                    f"{loc.url}: locked by {held.holder()}, which looks stale ({why}); "
                    f"pass --break-lease to take the store over"
                )
            loc.delete(LEASE_KEY)
        raise DatasetError(f"{loc.url}: could not take the lease (another writer races for it)")

    def refresh(self) -> None:
        """Write a new heartbeat if the lease is still ours."""
        held = read_lease(self.location)
        if held is None or held.token != self.token:
            return
        self.info = LeaseInfo(**{**asdict(self.info), "heartbeat": time.time()})
        self.location.put(LEASE_KEY, json.dumps(asdict(self.info)).encode())

    def set_run_id(self, run_id: str) -> None:
        """Record the run id once the store's metadata has one (``--resume``)."""
        self.info = LeaseInfo(**{**asdict(self.info), "run_id": run_id})
        self.refresh()

    def start_heartbeat(self, every: float = HEARTBEAT_S) -> None:
        def beat() -> None:
            while not self._stop.wait(every):
                try:
                    self.refresh()
                except Exception:  # noqa: BLE001 - a missed beat is retried; never kill the run
                    pass

        self._thread = threading.Thread(target=beat, name="autopath-lease", daemon=True)
        self._thread.start()

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        held = read_lease(self.location)
        if held is not None and held.token == self.token:
            self.location.delete(LEASE_KEY)

    def __enter__(self) -> Lease:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


class LeaseLost(DatasetError):
    """This writer's lease was broken or replaced: it must stop writing."""


def verify_lease(loc, token: str) -> None:
    """Raise ``LeaseLost`` unless the store's lease still carries ``token``."""
    held = read_lease_settled(loc)
    if held is None or held.token != token:
        who = "nobody" if held is None else held.holder()
        raise LeaseLost(f"{loc.url}: this run's lease is gone (now held by {who}); stopping")
