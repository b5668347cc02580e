from __future__ import annotations

import numpy as np

from formats.spool import BUFFER_ROWS, Spool
from pipelines.common.rows import Rows


def test_spooled_rows_equal_in_memory_rows_and_leave_nothing_behind(tmp_path):
    rng = np.random.default_rng(3)
    n = 3 * BUFFER_ROWS + 17  # several flushes and a partial buffer
    data = rng.normal(size=(n, 6, 6))
    stamps = rng.integers(0, 2**62, size=n)
    flags = rng.random(n) > 0.5
    with Spool(tmp_path) as spool:
        spooled = [spool((6, 6)), spool((), np.int64), spool((), np.bool_)]
        memory = [Rows((6, 6)), Rows((), np.int64), Rows((), np.bool_)]
        assert spooled[0].array.shape == (0, 6, 6)
        for i in range(n):
            for a, b, v in zip(spooled, memory, (data[i], stamps[i], flags[i])):
                a.append(v)
                b.append(v)
            if i == BUFFER_ROWS + 5:  # reading part-way sees everything appended so far
                np.testing.assert_array_equal(spooled[0].array, data[: i + 1])
        for a, b in zip(spooled, memory):
            assert len(a) == len(b) == n
            np.testing.assert_array_equal(a.array, b.array)
            assert a.array.dtype == b.array.dtype
        assert not spooled[0].array.flags.writeable
        folder = spool.dir
        assert folder.parent == tmp_path and folder.name.startswith(".scanloc-spool-")
    assert not folder.exists() and list(tmp_path.iterdir()) == []
