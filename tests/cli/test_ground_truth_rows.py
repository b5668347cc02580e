"""``scanloc_cli.run.GroundTruth``: the poses a run keeps for ``ground_truth.tum``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from formats import records as r
from formats.errors import DataError
from formats.spool import Spool
from scanloc_cli.run import QUAT_NORM_TOL, GroundTruth


def _pose(t: int, xyz, quat) -> r.Pose:
    return r.Pose(r.Header(t, "world"), np.asarray(xyz, float), np.asarray(quat, float))


def test_four_decimal_quaternions_are_normalised_and_stamps_kept(tmp_path: Path) -> None:
    q4 = [0.0, 0.0, 0.3827, 0.9239]  # 22.5° about z, as a 4-decimal exporter writes it
    with Spool(tmp_path) as sp:
        gt = GroundTruth(sp)
        for k in range(600):  # past the row buffer
            gt.add(1_000 + k, _pose(1_000 + k, [k * 0.01, 2.0, 0.1], q4))
        tr = gt.trajectory("world")
        assert gt.frame_id == "world" and len(tr.t_ns) == 600
        np.testing.assert_array_equal(tr.t_ns, 1_000 + np.arange(600))
        np.testing.assert_allclose(np.linalg.norm(tr.quat_xyzw, axis=1), 1.0, atol=1e-15)
        np.testing.assert_allclose(tr.quat_xyzw[0], np.array(q4) / np.linalg.norm(q4), atol=1e-15)
        np.testing.assert_allclose(tr.xyz[-1], [5.99, 2.0, 0.1])


@pytest.mark.parametrize("xyz,quat", [
    ([math.nan, 0, 0], [0, 0, 0, 1]),
    ([math.inf, 0, 0], [0, 0, 0, 1]),
    ([math.inf, -math.inf, 0], [0, 0, 0, 1]),
    ([0, 0, 0], [0, 0, 0, 0]),
    ([0, 0, 0], [0, 0, 0, 1 + 2 * QUAT_NORM_TOL]),
    ([0, 0, 0], [0, 0, math.nan, 1]),
])
def test_a_pose_that_is_not_one_is_a_data_error(tmp_path: Path, xyz, quat) -> None:
    with Spool(tmp_path) as sp:
        gt = GroundTruth(sp)
        gt.add(1, _pose(1, [0, 0, 0], [0, 0, 0, 1]))
        with pytest.raises(DataError, match="is not a pose"):
            gt.add(2, _pose(2, xyz, quat))
        assert len(gt.trajectory("world").t_ns) == 1
