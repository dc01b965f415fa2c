"""pipeline.atomicfile and the commands that write user-named files through it: whole or
not at all, no temporary file left behind."""

import errno

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from pipeline import objects
from pipeline.atomicfile import write_replacing

runner = CliRunner()


def _disk_full(tmp):
    tmp.write_bytes(b"half a fi")  # the writer got this far
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_write_replaces_the_file_and_returns_what_the_writer_returned(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("old")
    assert write_replacing(path, lambda tmp: tmp.write_text("new") and "done") == "done"
    assert path.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_a_failed_write_keeps_the_old_file_and_leaves_nothing_beside_it(tmp_path):
    path = tmp_path / "maps.npz"
    path.write_bytes(b"the old maps")
    with pytest.raises(OSError):
        write_replacing(path, _disk_full)
    assert path.read_bytes() == b"the old maps"
    assert [p.name for p in tmp_path.iterdir()] == ["maps.npz"]
    with pytest.raises(KeyboardInterrupt):  # Ctrl-C mid-write: the same
        write_replacing(path, lambda tmp: (tmp.write_bytes(b"x"), (_ for _ in ()).throw(KeyboardInterrupt)))
    assert path.read_bytes() == b"the old maps" and len(list(tmp_path.iterdir())) == 1


def test_the_temporary_name_keeps_the_suffix_unless_told_not_to(tmp_path):
    """np.savez appends .npz to a name without it (the rename would miss the file); a
    directory listed by suffix (the job records) must not see a half-written one."""
    names = []
    write_replacing(tmp_path / "m.npz", lambda tmp: (names.append(tmp.name), np.savez(tmp, a=np.arange(3))))
    assert names[0].startswith(".m.") and names[0].endswith(".tmp.npz")
    assert np.load(tmp_path / "m.npz")["a"].tolist() == [0, 1, 2]
    write_replacing(tmp_path / "j.json", lambda tmp: (names.append(tmp.name), tmp.write_text("{}")), keep_suffix=False)
    assert names[1].startswith(".j.json.") and names[1].endswith(".tmp")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["j.json", "m.npz"]


def test_an_export_that_fails_half_way_keeps_the_users_file(tmp_path, monkeypatch):
    out = tmp_path / "pliers.obj"
    out.write_text("my earlier export")
    monkeypatch.setattr(objects, "export_object", lambda inst, path: _disk_full(path))
    r = runner.invoke(app, ["objects", "export", "pliers", "--out", str(out)])
    assert r.exit_code == 2 and f"cannot write {out}: No space left on device" in r.output, r.output
    assert out.read_text() == "my earlier export"
    assert [p.name for p in tmp_path.iterdir()] == ["pliers.obj"]


def test_correspond_writes_maps_under_an_upper_case_suffix(tmp_path):
    """np.savez given a name ending in .NPZ writes NAME.NPZ.npz; the maps go to the name given."""
    m = objects.load_object("pliers", 0).mesh
    from pipeline.meshio import write_mesh

    write_mesh(tmp_path / "A.off", m.vertices, m.faces)
    out = tmp_path / "MAPS.NPZ"
    r = runner.invoke(app, ["correspond", str(tmp_path / "A.off"), str(tmp_path / "A.off"), "--out", str(out),
                            "--method", "icp"])
    assert r.exit_code == 0, r.output
    z = np.load(out)
    assert z["p2p_21"].shape == (m.n_vertices,) and (z["p2p_21"] == np.arange(m.n_vertices)).mean() > 0.95
    assert sorted(p.name for p in tmp_path.iterdir()) == ["A.off", "MAPS.NPZ"]
