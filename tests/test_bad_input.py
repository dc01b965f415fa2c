"""Bad input and broken setup: a message and exit 2, before anything runs; leftovers of
killed writers swept; two identical jobs at once compute each stage once."""

from __future__ import annotations

import json
import os
import re
import subprocess
import time

import pytest
from typer.testing import CliRunner

from cli.main import app
from conftest import FMGRASP

runner = CliRunner()


def _flat(text: str) -> str:
    return " ".join(re.sub("[│╭╮╰╯─]", " ", text).split())


def _no_jobs(home) -> bool:
    return not (home / "jobs").exists() or not list((home / "jobs").glob("*.json"))


@pytest.mark.parametrize("args, message", [
    (["segments", "teddy", "--kmeans-seed", "-1"], "greater than or equal to 0"),
    (["segments", "teddy", "--region", "-1"], "a segment index is >= 0"),
    (["segments", "teddy", "-k", "5", "--region", "5"], "there are 5 segments"),
    (["segments", "teddy", "--region", "tail"], "unknown part 'tail' of teddy"),
    (["segments", "teddy", "--seed", "3"], "deformation 0 is the source"),
    (["scan", "teddy", "--vertices", "50"], "at least 100"),
    (["run", "teddy", "-d", "0"], "unknown deformation 0"),
    (["run", "teddy", "-m", "fm,magic"], "unknown method magic"),
    (["run", "teddy", "--robot", "flying"], "'flying' is not one of 'arm', 'floating'"),
    (["run", "teddy", "--trials", "0"], "greater than or equal to 1"),
    (["match", "teddy", "-d", "0"], "a match needs a target deformation 1-4, or --target"),
    (["bench", "scale", "-d", "1,2"], "deformation 1 trial 1 is the warm-up's target"),
    (["bench", "scale", "--workers", "0"], "unknown worker count 0; valid: 1-64"),
    (["bench", "scale", "--object", "spoon"], "unknown object 'spoon'"),
    (["bench", "match", "--deformations", "0", "--perception", "groundtruth"], "deformation 0 is the source"),
    (["bench", "match", "--targets", "cousins"], "unknown --targets 'cousins'"),
    (["bench", "match", "--vertices", "50"], "--vertices must be at least 100 here"),
    (["bench", "match", "--plot", "errors.pdf"], "--plot must end in .png, got 'errors.pdf'"),
    (["bench", "match", "--plot", "/dev/null/errors.png"], "/dev/null is not a directory"),
    (["match", "teddy", "--target", "pliers-b"], "not an object of teddy's kind; valid: teddy-b, teddy-c"),
    (["run", "teddy", "--target", "teddy-b", "-d", "5"], "unknown deformation 5"),
    (["table1", "--variant", "z", "--objects", "pliers"], "--variant 'z': pliers has no variant pliers-z; valid: b, c"),
    (["table1", "--objects", "pliers:99", "-d", "1"], "--objects pliers:99: there are 7 segments (0-6)"),
    (["table1", "--objects", "pliers:left_handle,pliers:right_handle"], "names pliers with two regions"),
    (["segments", "teddy", "--broker", "redis//localhost"], "malformed broker URL"),
    (["segments", "teddy", "--broker", "redis://localhost:port/0"], "malformed broker URL"),
    (["segments", "teddy", "--broker", "http://localhost:6379"], "malformed broker URL"),
])
def test_bad_options_are_refused_before_anything_runs(home, args, message):
    out = runner.invoke(app, args)
    assert out.exit_code == 2, out.output
    assert message in _flat(out.output)
    assert _no_jobs(home)


def test_a_home_that_is_a_file_is_a_message(tmp_path, monkeypatch):
    bad = tmp_path / "afile"
    bad.write_text("")
    monkeypatch.setenv("FMGRASP_HOME", str(bad))
    for cmd in (["jobs"], ["cache", "info"], ["segments", "teddy"]):
        out = runner.invoke(app, cmd)
        assert out.exit_code == 2 and "is a file, not a directory" in out.output, cmd


def test_a_malformed_broker_url_in_the_environment_is_a_message_not_a_traceback(tmp_path):
    """FMGRASP_BROKER_URL is read when the Celery app is imported, which every command
    does: a bad one failed the import with a traceback (exit 1), `--help` included."""
    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home"), "FMGRASP_BROKER_URL": "redis//localhost"}
    helped = subprocess.run([FMGRASP, "--help"], env=env, capture_output=True, text=True, timeout=120)
    assert helped.returncode == 0 and "Traceback" not in helped.stderr, helped.stderr
    out = subprocess.run([FMGRASP, "segments", "pliers"], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "error: malformed broker URL 'redis//localhost'" in out.stderr


def test_a_store_path_that_cannot_be_made_is_a_message(home, tmp_path, monkeypatch):
    blocker = tmp_path / "afile"
    blocker.write_text("")
    for url in (f"file://{blocker}", f"file://{blocker}/sub"):
        monkeypatch.setenv("FMGRASP_STORE", url)
        out = runner.invoke(app, ["cache", "info"])
        assert out.exit_code == 2 and f"cannot open the artifact store {url!r}: cannot create" in out.output, out.output


def test_writing_to_a_directory_or_an_impossible_path_is_a_message(home, tmp_path):
    out = runner.invoke(app, ["objects", "export", "pliers", "--out", str(tmp_path)])
    assert out.exit_code == 2 and "is a directory; name a .obj or .ply file" in out.output
    out = runner.invoke(app, ["objects", "export", "pliers", "--out", str(tmp_path / "x.stl")])
    assert out.exit_code == 2 and "must end in .obj or .ply" in out.output
    (tmp_path / "d.obj").mkdir()
    out = runner.invoke(app, ["objects", "export", "pliers", "--out", str(tmp_path / "d.obj")])
    assert out.exit_code == 2 and "is a directory" in out.output
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    out = runner.invoke(app, ["objects", "render", "--out", str(blocker / "x.png")])
    assert out.exit_code == 2 and "cannot write" in out.output


def test_a_worker_with_an_unreachable_broker_fails_at_once(tmp_path):
    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home"), "FMGRASP_BROKER_URL": "redis://127.0.0.1:1/0"}
    t0 = time.monotonic()
    out = subprocess.run([FMGRASP, "worker"], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "cannot reach the broker" in out.stderr
    assert time.monotonic() - t0 < 30


def test_leftovers_of_killed_writers_are_swept(home):
    from workers.artifacts import LocalStore
    from workers.settings import load_settings

    s = load_settings()
    store = LocalStore(s.artifacts_dir)
    old_tmp = s.artifacts_dir / "ab" / ".tmp-abcdef12-0123"
    young_tmp = s.artifacts_dir / "ab" / ".tmp-abcdef12-4567"
    for d in (old_tmp, young_tmp):
        d.mkdir(parents=True)
        (d / "arrays.npz").write_bytes(b"x" * 1000)
    old_rrd = s.recordings_dir / "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b" / ".scan-source.rrd.abc.tmp"
    old_rrd.parent.mkdir(parents=True)
    old_rrd.write_bytes(b"x")
    hours_ago = time.time() - 2 * 3600
    for p in (old_tmp, old_rrd):
        os.utime(p, (hours_ago, hours_ago))
    from workers import recording

    assert store.sweep() == 1 and recording.sweep(s.recordings_dir) == 1
    assert not old_tmp.exists() and young_tmp.exists() and not old_rrd.exists()  # a live writer's stays


def test_two_identical_jobs_at_once_compute_each_stage_once(tmp_path):
    env = {**os.environ, "FMGRASP_HOME": str(tmp_path / "home")}
    env.pop("FMGRASP_BROKER_URL", None)
    cmd = [FMGRASP, "segments", "pliers", "--perception", "groundtruth", "--json"]
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    docs = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        docs.append(json.loads(out))
    for i, stage in enumerate(("object_mesh", "segment", "region")):
        hits = sorted(d["stages"][i]["cache_hit"] for d in docs)
        assert hits == [False, True], (stage, hits)  # one computed it, the other waited and read it
    assert docs[0]["outputs"]["segment"]["key"] == docs[1]["outputs"]["segment"]["key"]
