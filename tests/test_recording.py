"""Rerun recording files: complete or absent."""

from __future__ import annotations

import numpy as np
import pytest
import rerun as rr

from workers.recording import stage_recording


def test_a_stage_recording_that_fails_leaves_no_file(tmp_path):
    job = "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b"
    with stage_recording(tmp_path, job, "segment", "source") as rec:
        rec.log("x", rr.Points3D(np.zeros((3, 3))))
    with pytest.raises(RuntimeError):
        with stage_recording(tmp_path, job, "mesh", "source"):
            raise RuntimeError("stage failed")
    assert sorted(p.name for p in (tmp_path / job).iterdir()) == ["segment-source.rrd"]  # no .tmp left


def test_stage_recordings_of_one_job_do_not_leak_threads(tmp_path):
    """rerun never drops a Python stream (two threads each): files of one job share one."""
    import os
    import uuid

    def threads() -> int:
        return len(os.listdir(f"/proc/{os.getpid()}/task"))

    job = str(uuid.uuid4())
    with stage_recording(tmp_path, job, "scan", "warm") as rec:  # the job's stream, made once
        rec.log("x", rr.Points3D([[0.0, 0.0, 0.0]]), static=True)
    before = threads()
    for i in range(20):
        with stage_recording(tmp_path, job, "mesh", f"t{i}") as rec:
            rec.log(f"only_{i}", rr.Points3D([[float(i), 0.0, 0.0]]), static=True)
    assert threads() <= before + 1
    files = sorted((tmp_path / job).glob("mesh-t*.rrd"))
    assert len(files) == 20 and all(f.stat().st_size > 0 for f in files)
    assert not list((tmp_path / job).glob(".*.tmp"))
