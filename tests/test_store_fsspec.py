"""The fsspec store (workers/store_fsspec.py): what tests/test_store.py checks of the local
store, on memory:// and file://, plus what publishing by "manifest last" must guarantee:
an artifact is invisible until its manifest is written, a damaged object is detected, one
key's concurrent writers end with one valid artifact, sweep clears killed writers'
leftovers only, the compute lease, and FMGRASP_STORE through the executor and the CLI."""

from __future__ import annotations

import json
import threading
import time
import uuid

import numpy as np
import pytest
from typer.testing import CliRunner

from workers.artifacts import CorruptArtifactError, InvalidKeyError, MissingArtifactError, artifact_key
from workers.store_fsspec import MANIFEST, FsspecStore


def key(i=0):
    return artifact_key("segment", 1, {"clusters": 7, "i": i}, {}, {"dataset": 1})


@pytest.fixture(params=["memory", "file"])
def url(request, tmp_path):
    if request.param == "memory":
        return f"memory://fmgrasp-test-{uuid.uuid4().hex}"  # memory:// is one dict per process
    return f"file://{tmp_path}/store"


@pytest.fixture
def store(url):
    s = FsspecStore(url, settle_s=0.02, poll_s=0.02)
    yield s
    s.clear()


def objects(store, k=None):
    """The names of every object under the store (or one key's prefix), relative to it."""
    root = store.root if k is None else f"{store.root}/{k[:2]}/{k}"
    return sorted(p[len(root) + 1:] for p in store.fs.find(root))


def arrays_path(store, k):
    [name] = [n for n in objects(store, k) if n.startswith("arrays-")]
    return f"{store.root}/{k[:2]}/{k}/{name}"


def manifest_path(store, k):
    return f"{store.root}/{k[:2]}/{k}/{MANIFEST}"


# -- what tests/test_store.py checks of LocalStore --------------------------------------

def test_put_get_roundtrip_preserves_arrays_and_meta(store):
    k = key()
    arrays = {"labels": np.arange(10, dtype=np.int64), "v": np.random.default_rng(0).random((10, 3)),
              "scalar": np.asarray(2.5), "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3))}
    store.put(k, "segment", arrays, {"clusters": 7})
    a = FsspecStore(store.location).get(k)  # a fresh instance: nothing from memory
    assert a.stage == "segment" and a.meta == {"clusters": 7}
    np.testing.assert_array_equal(a.arrays["labels"], arrays["labels"])
    assert a.arrays["v"].dtype == np.float64 and np.array_equal(a.arrays["v"], arrays["v"])
    assert a.arrays["scalar"].shape == () and float(a.arrays["scalar"]) == 2.5
    assert np.array_equal(a.arrays["fortran"], arrays["fortran"])
    assert store.keys() == [k] and store.exists(k)
    assert not a.arrays["v"].flags.writeable
    assert store.size_bytes() > 10 * 8 + 30 * 8


def test_equal_arrays_are_equal_bytes(store):
    """Deterministic bytes: the arrays object is named by its content, so equal arrays under
    two keys are two objects of one name and equal bytes."""
    for i in (1, 2):
        store.put(key(i), "segment", {"x": np.arange(100)}, {})
    p1, p2 = arrays_path(store, key(1)), arrays_path(store, key(2))
    assert p1.rsplit("/", 1)[1] == p2.rsplit("/", 1)[1]
    assert store.fs.cat_file(p1) == store.fs.cat_file(p2)


def test_missing_key_raises(store):
    with pytest.raises(MissingArtifactError):
        store.get(key())
    assert not store.exists(key()) and store.keys() == []


@pytest.mark.parametrize("bad", ["../../x", "a" * 63, "A" * 64, "g" * 64, "", "a" * 64 + "/.."])
def test_bad_keys_are_refused_before_touching_a_path(store, bad):
    for op in (store.exists, store.get, store.delete):
        with pytest.raises(InvalidKeyError):
            op(bad)
    with pytest.raises(InvalidKeyError):
        store.put(bad, "x", {}, {})
    with pytest.raises(InvalidKeyError):
        with store.computing(bad):
            pass
    assert objects(store) == []


def test_pickled_object_arrays_are_refused(store):
    with pytest.raises(ValueError, match="object"):
        store.put(key(), "s", {"x": np.array([{"a": 1}], dtype=object)}, {})
    assert objects(store) == []


def test_delete_and_clear(store):
    for i in range(3):
        store.put(key(i), "s", {"x": np.zeros(100)}, {})
    store.delete(key(0))
    store.delete(key(0))  # deleting what is gone is no error
    assert store.keys() == sorted([key(1), key(2)]) and objects(store, key(0)) == []
    assert store.clear() == 2 and store.keys() == [] and store.size_bytes() == 0


# -- damage -----------------------------------------------------------------------------

def _flip_arrays_byte(store, k):
    p = arrays_path(store, k)
    data = bytearray(store.fs.cat_file(p))
    data[len(data) // 2] ^= 0xFF
    store.fs.pipe_file(p, bytes(data))


def _edit_manifest(store, k):
    p = manifest_path(store, k)
    store.fs.pipe_file(p, store.fs.cat_file(p).replace(b'"clusters":7', b'"clusters":8'))


def _forge_manifest(store, k):
    """A manifest rewritten with a matching hash but another key's name in it."""
    p = manifest_path(store, k)
    body = store.fs.cat_file(p).partition(b"\n")[2].replace(k.encode(), key(99).encode())
    import hashlib

    store.fs.pipe_file(p, hashlib.sha256(body).hexdigest().encode() + b"\n" + body)


def _truncate_manifest(store, k):
    p = manifest_path(store, k)
    store.fs.pipe_file(p, store.fs.cat_file(p)[:40])


def _remove_arrays(store, k):
    store.fs.rm_file(arrays_path(store, k))


@pytest.mark.parametrize("damage", [_flip_arrays_byte, _edit_manifest, _forge_manifest, _truncate_manifest,
                                    _remove_arrays])
def test_damaged_artifact_is_detected_and_put_replaces_it(store, damage):
    k = key()
    store.put(k, "segment", {"x": np.arange(1000)}, {"clusters": 7})
    damage(store, k)
    with pytest.raises(CorruptArtifactError):
        store.get(k)
    store.put(k, "segment", {"x": np.arange(1000)}, {"clusters": 7})
    a = store.get(k)
    assert a.arrays["x"].sum() == 499500 and a.meta == {"clusters": 7}


# -- manifest last: the visibility point -----------------------------------------------

def _killed_before_manifest(store, monkeypatch, k, value=0):
    """A put() whose process dies after its arrays object and before its manifest (having
    checked, like a second writer, before the first one's manifest was there)."""
    real = store._write

    def write(path, data):
        if path.endswith("/" + MANIFEST):
            raise KeyboardInterrupt("killed")
        real(path, data)

    with monkeypatch.context() as m:
        m.setattr(store, "exists", lambda _k: False)
        m.setattr(store, "_write", write)
        with pytest.raises(KeyboardInterrupt):
            store.put(k, "segment", {"x": np.full(10, value)}, {})


def test_an_artifact_without_its_manifest_is_invisible(store, monkeypatch):
    k = key()
    _killed_before_manifest(store, monkeypatch, k)
    assert [n for n in objects(store, k) if n.startswith("arrays-")]  # its arrays are there ...
    assert not store.exists(k) and store.keys() == []  # ... and nobody sees them
    with pytest.raises(MissingArtifactError):
        store.get(k)
    # a later writer completes it
    store.put(k, "segment", {"x": np.full(10, 7)}, {})
    assert store.exists(k) and (store.get(k).arrays["x"] == 7).all()


def test_a_reader_never_sees_a_rewrite_in_progress(url):
    """A second writer of a key (one that checked before the first finished) rewrites both
    objects: a reader meanwhile must see the whole artifact every time, never a file that
    is still growing (a file:// store that wrote in place would fail this)."""
    k = key()
    reader = FsspecStore(url)
    writer = FsspecStore(url)
    writer.exists = lambda _k: False  # always rewrites
    big = {"x": np.arange(300_000, dtype=np.int64)}
    writer.put(k, "segment", big, {"n": 1})
    stop, errors = threading.Event(), []

    def rewrite():
        while not stop.is_set():
            writer.put(k, "segment", big, {"n": 1})

    t = threading.Thread(target=rewrite)
    t.start()
    try:
        for _ in range(30):
            try:
                assert reader.get(k).arrays["x"][-1] == 299_999
            except CorruptArtifactError as e:
                errors.append(e)
    finally:
        stop.set()
        t.join()
        reader.clear()
    assert errors == []


@pytest.mark.parametrize("same", [True, False], ids=["same-content", "different-content"])
def test_concurrent_writers_of_one_key_end_with_one_valid_artifact(store, same):
    k = key()
    for _round in range(3):
        barrier = threading.Barrier(4)
        returned, failures = [], []

        def write(value):
            s = FsspecStore(store.location)
            barrier.wait()
            try:
                v = 5 if same else value
                a = s.put(k, "segment", {"x": np.full(300_000, v, np.int64)}, {"writer": v})
                assert (a.arrays["x"] == a.meta["writer"]).all()
                returned.append(a.meta["writer"])
            except BaseException as e:  # noqa: BLE001 - reported by the assertion below
                failures.append(e)

        threads = [threading.Thread(target=write, args=(v,)) for v in (1, 2, 3, 4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(30)
        assert failures == [] and len(returned) == 4
        a = store.get(k)
        assert a.meta["writer"] in (1, 2, 3, 4, 5) and (a.arrays["x"] == a.meta["writer"]).all()
        assert store.keys() == [k]
        if same:  # one content, one name: nothing left over
            assert len(objects(store, k)) == 2
        else:  # the losers' arrays are orphans, which sweep removes (and nothing else)
            store.sweep(max_age_s=0)
            assert len(objects(store, k)) == 2 and store.get(k).meta == a.meta
        store.delete(k)
    assert store.keys() == [] and objects(store) == []


# -- sweep ------------------------------------------------------------------------------

def test_sweep_removes_stale_leftovers_and_keeps_fresh_ones_and_artifacts(store, monkeypatch):
    stale, fresh, done, orphaned = key(1), key(2), key(3), key(4)
    store.put(done, "segment", {"x": np.arange(3)}, {})
    store.put(orphaned, "segment", {"x": np.arange(4)}, {})
    _killed_before_manifest(store, monkeypatch, stale)
    _killed_before_manifest(store, monkeypatch, orphaned, value=9)  # an arrays object no manifest names
    store.fs.makedirs(f"{store.root}/{stale[:2]}", exist_ok=True)
    store.fs.pipe_file(f"{store.root}/{stale[:2]}/.lease-{stale}",
                       json.dumps({"owner": "dead", "t": time.time() - 3600}).encode())
    time.sleep(0.6)
    _killed_before_manifest(store, monkeypatch, fresh)
    before = set(objects(store))

    assert store.sweep(max_age_s=0.4) == 3  # stale's arrays and lease, orphaned's second arrays
    after = set(objects(store))
    assert not any(stale in p for p in after)
    assert {p for p in before if fresh in p} <= after  # a live writer's, seconds old
    assert store.keys() == sorted([done, orphaned])
    assert (store.get(orphaned).arrays["x"] == np.arange(4)).all()
    assert len(objects(store, orphaned)) == 2
    assert store.sweep(max_age_s=0.4) == 0


# -- the compute lease ------------------------------------------------------------------

def test_concurrent_computers_of_one_key_compute_it_once(store):
    k = key()
    computed, results = [], []

    def job():
        s = FsspecStore(store.location, settle_s=0.2, poll_s=0.02)
        if s.exists(k):
            results.append(s.get(k).meta)
            return
        with s.computing(k):
            if not s.exists(k):  # what workers.contract.cached does
                computed.append(1)
                time.sleep(0.3)
                s.put(k, "segment", {"x": np.arange(3)}, {"by": threading.get_ident()})
            results.append(s.get(k).meta)

    threads = [threading.Thread(target=job) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert len(computed) == 1 and len(results) == 3 and len({r["by"] for r in results}) == 1
    assert not [p for p in objects(store) if ".lease-" in p]  # released


def test_a_dead_holders_lease_expires_and_a_live_one_is_refreshed(url):
    k = key()
    lease = f"{k[:2]}/.lease-{k}"
    s = FsspecStore(url, lease_ttl_s=0.4, settle_s=0.01, poll_s=0.02)
    s.fs.makedirs(f"{s.root}/{k[:2]}", exist_ok=True)
    s.fs.pipe_file(f"{s.root}/{lease}", json.dumps({"owner": "dead", "t": time.time()}).encode())
    t0 = time.monotonic()
    with s.computing(k):  # waits for the dead holder's lease to expire, then takes it
        waited = time.monotonic() - t0
        mine = json.loads(s.fs.cat_file(f"{s.root}/{lease}"))
        time.sleep(0.5)  # longer than the TTL: the holder's heartbeat keeps it
        refreshed = json.loads(s.fs.cat_file(f"{s.root}/{lease}"))
    assert 0.35 < waited < 3
    assert mine["owner"] != "dead" and refreshed["owner"] == mine["owner"] and refreshed["t"] > mine["t"]
    assert time.time() - refreshed["t"] < 0.4
    assert not s.fs.exists(f"{s.root}/{lease}")
    s.clear()


# -- FMGRASP_STORE: settings, executor, CLI --------------------------------------------

@pytest.mark.parametrize("bad, says", [("nosuch://x", "unknown protocol 'nosuch'"),
                                       ("/just/a/path", "is not a URL"),
                                       ("file://", "names no bucket or directory")])
def test_a_bad_store_url_is_a_setup_error_and_exit_2(home, monkeypatch, bad, says):
    from cli.main import app
    from workers.artifacts import open_store
    from workers.settings import SetupError, load_settings

    with monkeypatch.context() as m:  # unset again before `home` reconfigures the app
        m.setenv("FMGRASP_STORE", bad)
        with pytest.raises(SetupError, match=says):
            open_store(load_settings())
        out = CliRunner().invoke(app, ["cache", "info"])
    assert out.exit_code == 2 and says in out.stderr and "Traceback" not in out.output


def test_a_protocol_without_its_package_says_which_to_install(monkeypatch):
    import fsspec

    from workers.settings import SetupError, check_store_url

    def missing(protocol):
        raise ImportError("Install s3fs to access S3")

    monkeypatch.setattr(fsspec, "get_filesystem_class", missing)
    with pytest.raises(SetupError, match="s3fs"):
        check_store_url("s3://bucket/fmgrasp")


def test_a_stage_runs_and_caches_on_a_file_url_store(home, monkeypatch, tmp_path):
    """FMGRASP_STORE reaches every store the executor and the CLI open: a stage's artifact
    lands under the URL (none under FMGRASP_HOME), is a cache hit the second time, a job
    graph is stored and read back through it, and `fmgrasp cache` reports and clears it."""
    from cli.main import app
    from workers import executor, jobspecs

    root = tmp_path / "shared-store"
    monkeypatch.setenv("FMGRASP_STORE", f"file://{root}")
    job = "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b"
    params = {"object": "cable", "deformation": 0, "vertices": None}
    first = executor.run_node("object_mesh", params, context={"job_id": job})
    again = executor.run_node("object_mesh", params, context={"job_id": job})
    assert not first["cache_hit"] and again["cache_hit"] and again["key"] == first["key"]
    assert (root / first["key"][:2] / first["key"] / MANIFEST).is_file()
    assert not any(home.rglob("*.npz")) and not any(home.rglob("manifest*"))  # nothing in the local store

    store = executor.get_store()
    assert isinstance(store, FsspecStore) and store.get(first["key"]).stage == "object_mesh"
    graph = jobspecs.build(job, "segments", {"object": "cable", "deformation": 0, "perception": "groundtruth",
                                             "vertices": None, "region": 1})
    graph_key = executor.store_graph(store, graph)
    assert list(executor.load_graph(executor.get_store(), graph_key)[0].nodes) == list(graph.nodes)

    runner = CliRunner()
    info = json.loads(runner.invoke(app, ["cache", "info", "--json"]).stdout)
    assert info["store"] == f"file://{root}" and info["per_stage"] == {"object_mesh": 1, "graph": 1}
    out = runner.invoke(app, ["cache", "clear", "--yes"])
    assert out.exit_code == 0 and "deleted 2 artifacts" in out.stdout and store.keys() == []
