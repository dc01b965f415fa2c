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
