"""The artifact store: keys, atomic writes, verification on read, key validation."""

import multiprocessing as mp

import numpy as np
import pytest

from workers.artifacts import (
    CorruptArtifactError,
    InvalidKeyError,
    LocalStore,
    MissingArtifactError,
    artifact_key,
)

VERSIONS = {"dataset": 1, "numpy": "2.0"}


def key(stage="segment", version=1, params=None, inputs=None, versions=VERSIONS):
    return artifact_key(stage, version, params or {"clusters": 7}, inputs or {}, versions)


def test_same_inputs_same_key_and_param_order_does_not_matter():
    assert key(params={"a": 1, "b": 2}) == key(params={"b": 2, "a": 1})
    assert len(key()) == 64 and int(key(), 16) >= 0


@pytest.mark.parametrize(
    "other",
    [
        dict(params={"clusters": 8}),
        dict(version=2),
        dict(stage="plan"),
        dict(versions={**VERSIONS, "dataset": 2}),
        dict(versions={**VERSIONS, "numpy": "2.1"}),
        dict(inputs={"mesh": "a" * 64}),
    ],
)
def test_changed_parameter_version_or_input_changes_key(other):
    assert key(**other) != key()


def test_put_get_roundtrip_preserves_arrays_and_meta(tmp_path):
    store = LocalStore(tmp_path)
    k = key()
    arrays = {"labels": np.arange(10, dtype=np.int64), "v": np.random.default_rng(0).random((10, 3)),
              "scalar": np.asarray(2.5), "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3))}
    store.put(k, "segment", arrays, {"clusters": 7})
    a = store.get(k)
    assert a.stage == "segment" and a.meta == {"clusters": 7}
    np.testing.assert_array_equal(a.arrays["labels"], arrays["labels"])
    assert a.arrays["v"].dtype == np.float64 and np.array_equal(a.arrays["v"], arrays["v"])
    assert a.arrays["scalar"].shape == () and float(a.arrays["scalar"]) == 2.5
    assert np.array_equal(a.arrays["fortran"], arrays["fortran"])
    assert store.keys() == [k]
    assert not a.arrays["v"].flags.writeable


def test_missing_key_raises(tmp_path):
    with pytest.raises(MissingArtifactError):
        LocalStore(tmp_path).get(key())


@pytest.mark.parametrize("bad", ["../../x", "a" * 63, "A" * 64, "g" * 64, "", "a" * 64 + "/.."])
def test_bad_keys_are_refused_before_touching_a_path(tmp_path, bad):
    store = LocalStore(tmp_path)
    for op in (store.exists, store.get, store.delete):
        with pytest.raises(InvalidKeyError):
            op(bad)
    with pytest.raises(InvalidKeyError):
        store.put(bad, "x", {}, {})
    assert list(tmp_path.iterdir()) == []


def _damage_npz(d):
    p = d / "arrays.npz"
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))


def _damage_manifest(d):
    p = d / "manifest.json"
    p.write_text(p.read_text().replace('"clusters":7', '"clusters":8'))


def _remove_npz(d):
    (d / "arrays.npz").unlink()


def _remove_manifest(d):
    (d / "manifest.json").unlink()


def _remove_manifest_hash(d):
    (d / "manifest.sha256").unlink()


@pytest.mark.parametrize("damage", [_damage_npz, _damage_manifest, _remove_npz, _remove_manifest, _remove_manifest_hash])
def test_damaged_artifact_is_detected(tmp_path, damage):
    store = LocalStore(tmp_path)
    k = key()
    store.put(k, "segment", {"x": np.arange(1000)}, {"clusters": 7})
    damage(tmp_path / k[:2] / k)
    assert not store.exists(k) or damage in (_damage_npz, _damage_manifest)  # those need the hashes
    with pytest.raises(CorruptArtifactError):
        store.get(k)
    # put() over a damaged artifact replaces it with a good one
    store.put(k, "segment", {"x": np.arange(1000)}, {"clusters": 7})
    assert store.get(k).arrays["x"].sum() == 499500


def test_pickled_object_arrays_are_refused(tmp_path):
    with pytest.raises(ValueError, match="object"):
        LocalStore(tmp_path).put(key(), "s", {"x": np.array([{"a": 1}], dtype=object)}, {})


def _writer(root, k, value, barrier):
    store = LocalStore(root)
    barrier.wait()
    a = store.put(k, "segment", {"x": np.full(200_000, value, np.int64)}, {"writer": value})
    assert a.arrays["x"][0] == a.meta["writer"]


def test_two_concurrent_writers_leave_one_valid_artifact(tmp_path):
    k = key()
    ctx = mp.get_context("fork")
    for _round in range(3):
        barrier = ctx.Barrier(2)
        procs = [ctx.Process(target=_writer, args=(tmp_path, k, v, barrier)) for v in (1, 2)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(30)
        assert [p.exitcode for p in procs] == [0, 0]
        a = LocalStore(tmp_path).get(k)
        assert a.meta["writer"] in (1, 2) and (a.arrays["x"] == a.meta["writer"]).all()
        leftovers = [p for p in (tmp_path / k[:2]).iterdir() if p.name != k]
        assert leftovers == []
        LocalStore(tmp_path).delete(k)
    assert LocalStore(tmp_path).keys() == []


def test_clear_and_size(tmp_path):
    store = LocalStore(tmp_path)
    for i in range(3):
        store.put(key(params={"i": i}), "s", {"x": np.zeros(100)}, {})
    assert store.size_bytes() > 3 * 800
    assert store.clear() == 3 and store.keys() == []

