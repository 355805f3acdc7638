"""dataset.store: what counts as our store, the one-writer lease, stale leases, lost leases."""

from __future__ import annotations

import json
import multiprocessing
import os
import socket
import threading
import time
from functools import partial

import pytest
from fixtures import synthetic_shard, synthetic_worlds, write_synthetic_dataset, writer_metadata

from autopath_data.dataset import store as st
from autopath_data.dataset.store import Location
from autopath_data.dataset.writer import DatasetLayout, DatasetWriter
from autopath_data.errors import DatasetError


def _dead_pid() -> int:
    """A pid that is not running now (the highest free one below pid_max)."""
    pid = 2**22 - 1
    while pid > 1:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            pass
        pid -= 1
    raise RuntimeError("no free pid")


def _fake_lease(loc: Location, host: str, pid: int, heartbeat: float) -> None:
    info = {
        "run_id": "f" * 32,
        "token": "t" * 32,
        "host": host,
        "pid": pid,
        "started": heartbeat,
        "heartbeat": heartbeat,
    }
    loc.put(st.LEASE_KEY, json.dumps(info).encode())


def test_store_state_tells_ours_from_everything_else(tmp_path):
    assert st.store_state(Location(str(tmp_path / "none"))) is st.StoreState.ABSENT
    (tmp_path / "empty").mkdir()
    assert st.store_state(Location(str(tmp_path / "empty"))) is st.StoreState.EMPTY
    (tmp_path / "f").write_text("x")
    assert st.store_state(Location(str(tmp_path / "f"))) is st.StoreState.FILE
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "zarr.json").write_text('{"zarr_format": 3, "node_type": "group"}')
    assert st.store_state(Location(str(tmp_path / "user"))) is st.StoreState.FOREIGN
    write_synthetic_dataset(tmp_path / "ds", n_shards=1, samples_per_shard=8, paths_per_shard=2)
    assert st.store_state(Location(str(tmp_path / "ds"))) is st.StoreState.OURS
    assert st.store_state(Location("memory://store-state/none")) is st.StoreState.ABSENT


def test_writer_create_never_touches_foreign_data(tmp_path):
    lay = DatasetLayout(n_shards=1, samples_per_shard=8, paths_per_shard=2, worlds_per_shard=1)
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("thesis")
    for overwrite in (False, True):
        with pytest.raises(DatasetError, match="not an AutoPath dataset"):
            DatasetWriter.create(user, lay, overwrite=overwrite)
    assert os.listdir(user) == ["notes.txt"]
    import fsspec

    fsspec.filesystem("memory").pipe("/writer-user/a.txt", b"keep")
    with pytest.raises(DatasetError, match="not an AutoPath dataset"):
        DatasetWriter.create("memory://writer-user", lay, overwrite=True)
    assert fsspec.filesystem("memory").cat("/writer-user/a.txt") == b"keep"


def test_one_lease_at_a_time_and_release(tmp_path):
    loc = Location(str(tmp_path / "s"))
    a = st.Lease.acquire(loc, run_id="a" * 32)
    with pytest.raises(DatasetError, match=f"in use by run {'a' * 12}.*pid {os.getpid()}"):
        st.Lease.acquire(loc, run_id="b" * 32)
    with pytest.raises(DatasetError, match="in use by"):  # a live lease is never broken
        st.Lease.acquire(loc, run_id="b" * 32, break_stale=True)
    a.release()
    assert not (tmp_path / "s" / st.LEASE_KEY).exists()
    b = st.Lease.acquire(loc, run_id="b" * 32)
    a.release()  # releasing a lease that is no longer ours leaves the new holder's alone
    assert st.read_lease(loc).token == b.token
    b.release()


def test_heartbeat_refreshes_the_lease(tmp_path):
    loc = Location(str(tmp_path / "hb"))
    lease = st.Lease.acquire(loc, run_id="c" * 32)
    first = st.read_lease(loc).heartbeat
    lease.start_heartbeat(every=0.05)
    time.sleep(0.3)
    assert st.read_lease(loc).heartbeat > first
    lease.release()


@pytest.mark.parametrize(
    "where, why",
    [
        ("dead-pid", "no longer runs on this host"),
        ("old-heartbeat", "no heartbeat for"),
    ],
)
def test_stale_leases_are_named_and_broken_only_when_asked(tmp_path, where, why):
    loc = Location(str(tmp_path / "stale"))
    if where == "dead-pid":
        _fake_lease(loc, socket.gethostname(), _dead_pid(), time.time())
    else:
        _fake_lease(loc, "another-host", 12345, time.time() - 10 * st.STALE_S)
    with pytest.raises(DatasetError, match=f"looks stale \\(.*{why}.*--break-lease"):
        st.Lease.acquire(loc, run_id="d" * 32)
    lease = st.Lease.acquire(loc, run_id="d" * 32, break_stale=True)
    assert st.read_lease(loc).token == lease.token
    lease.release()


def test_a_live_lease_on_another_host_is_respected(tmp_path):
    loc = Location(str(tmp_path / "remote-holder"))
    _fake_lease(loc, "another-host", 12345, time.time())
    with pytest.raises(DatasetError, match="in use by .*host another-host"):
        st.Lease.acquire(loc, run_id="e" * 32, break_stale=True)


def test_an_unreadable_lock_still_locks(tmp_path):
    loc = Location(str(tmp_path / "garbled"))
    loc.put(st.LEASE_KEY, b"\x00not json")
    with pytest.raises(DatasetError, match="unreadable"):
        st.Lease.acquire(loc, run_id="f" * 32)


def test_a_lease_being_filled_is_read_again_not_broken(tmp_path):
    # A lease seen between its creation and its content (a filesystem without atomic
    # creation) is read again: the live holder behind it is respected even with break_stale.
    loc = Location(str(tmp_path / "filling"))
    (tmp_path / "filling").mkdir()
    (tmp_path / "filling" / st.LEASE_KEY).write_bytes(b"")
    filler = threading.Timer(0.1, _fake_lease, (loc, "another-host", 12345, time.time()))
    filler.start()
    try:
        with pytest.raises(DatasetError, match="in use by .*host another-host"):
            st.Lease.acquire(loc, run_id="e" * 32, break_stale=True)
    finally:
        filler.join()


def _race_for_lease(root: str, run_id: str, go, done, out) -> None:
    go.wait()
    try:
        lease = st.Lease.acquire(Location(root), run_id=run_id)
        out.put("won")
        done.wait(60)  # held until every racer has looked
        lease.release()
    except DatasetError as e:
        out.put(str(e))


def test_runs_racing_for_a_fresh_store_see_one_holder(tmp_path):
    # Processes released together on an empty store: one takes the lease, every other one is
    # told it is in use (never that an empty, half-made lease looks stale).
    ctx = multiprocessing.get_context("fork")
    for attempt in range(3):
        root = str(tmp_path / f"race{attempt}")
        go, done, out = ctx.Event(), ctx.Event(), ctx.Queue()
        procs = [ctx.Process(target=_race_for_lease, args=(root, f"{k:032d}", go, done, out))
                 for k in range(6)]  # fmt: skip
        for p in procs:
            p.start()
        go.set()
        said = [out.get(timeout=60) for _ in procs]
        done.set()
        for p in procs:
            p.join(timeout=60)
        assert said.count("won") == 1, said
        assert all("in use by" in m for m in said if m != "won"), said
        assert [n for n in os.listdir(root) if n.endswith(".tmp")] == []


def test_memory_url_lease_is_exclusive():
    loc = Location("memory://lease-test/ds")
    a = st.Lease.acquire(loc, run_id="1" * 32)
    with pytest.raises(DatasetError, match="in use by"):
        st.Lease.acquire(loc, run_id="2" * 32)
    a.release()
    assert st.read_lease(loc) is None


def test_a_writer_whose_lease_is_lost_writes_nothing_more(tmp_path):
    lay = DatasetLayout(n_shards=2, samples_per_shard=8, paths_per_shard=2, worlds_per_shard=1)
    loc = Location(str(tmp_path / "lost"))
    lease = st.Lease.acquire(loc, run_id="9" * 32)
    w = DatasetWriter.create(loc.url, lay, writer_metadata(["fmm"]), lease=lease)
    assert w.run_id == "9" * 32
    w.guard = partial(st.verify_lease, loc, lease.token)
    worlds = synthetic_worlds(2)
    w.write_shard(0, *synthetic_shard(lay, 0), [worlds[0]])
    marker = json.loads(loc.get("manifest/shard-000000.json"))
    assert marker["run_id"] == "9" * 32
    # Someone broke the lease and took the store: this writer must stop before writing.
    loc.delete(st.LEASE_KEY)
    other = st.Lease.acquire(loc, run_id="8" * 32)
    with pytest.raises(st.LeaseLost, match="lease is gone"):
        w.write_shard(1, *synthetic_shard(lay, 1), [worlds[1]])
    assert loc.get("manifest/shard-000001.json") is None
    assert w.completed_shards() == [0]
    other.release()


def test_markers_of_another_run_do_not_count(tmp_path):
    w = write_synthetic_dataset(tmp_path / "ds", n_shards=3, samples_per_shard=8, paths_per_shard=2)
    loc = w.location
    m = json.loads(loc.get("manifest/shard-000001.json"))
    m["run_id"] = "0" * 32
    loc.put("manifest/shard-000001.json", json.dumps(m).encode())
    assert w.completed_shards() == [0, 2]
    assert w.foreign_markers() == {"shard": [1], "world": []}


def test_clear_store_keeps_the_lease_and_refuses_foreign(tmp_path):
    w = write_synthetic_dataset(tmp_path / "ds", n_shards=1, samples_per_shard=8, paths_per_shard=2)
    lease = st.Lease.acquire(w.location, run_id="7" * 32)
    st.clear_store(w.location)
    assert os.listdir(tmp_path / "ds") == [st.LEASE_KEY]
    lease.release()
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "x").write_text("x")
    with pytest.raises(DatasetError, match="not an AutoPath dataset"):
        st.clear_store(Location(str(tmp_path / "user")))
    assert (tmp_path / "user" / "x").exists()
