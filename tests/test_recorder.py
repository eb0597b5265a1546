"""The recording's per-robot series (:class:`mobman.world.recorder._TeamSeries`): a team's row
written as one block per robot size gives what assigning each robot's row gives, for teams of
one size and of mixed sizes, in memory and streamed to disk, and falls back to numpy's
row assignment (broadcasting, casting, its errors) for values that are not one vector each.
"""

from __future__ import annotations

import numpy as np
import pytest

from mobman.world.recorder import DiskArrays, _TeamSeries


def _reference(sizes, rows):
    """Each robot's (N, size) array, filled row by row by numpy's assignment."""
    out = [np.full((len(rows), s), np.nan) for s in sizes]
    for k, values in enumerate(rows):
        for a, value in zip(out, values, strict=True):
            a[k] = value
    return out


@pytest.mark.parametrize("sizes", [[6, 6, 6], [5] * 17, [6, 9, 6, 10, 9, 6], [50]])
@pytest.mark.parametrize("on_disk", [False, True])
@pytest.mark.parametrize("gather", [False, True])
def test_team_rows_equal_robot_by_robot_rows(tmp_path, sizes, on_disk, gather) -> None:
    rng = np.random.default_rng(len(sizes))
    N = 7
    rows = [[rng.standard_normal(s) for s in sizes] for _ in range(N - 2)]
    rows[1] = [r.astype(np.float32) for r in rows[1]]  # cast as numpy casts a row
    rows[2] = [list(r) for r in rows[2]]  # plain lists
    spill = DiskArrays(tmp_path) if on_disk else None
    series = _TeamSeries(np.full if spill is None else spill.new, N, sizes)
    series._gather = gather  # either path, whatever the team's size
    for k, values in enumerate(rows):
        series.write(k, values)
    ref = _reference(sizes, rows)
    for a, b, s in zip(series.arrays, ref, sizes, strict=True):
        assert a.shape == (N, s) and a.dtype == np.float64 and a.flags.c_contiguous
        np.testing.assert_array_equal(a[: N - 2], b)
        assert np.isnan(a[N - 2 :]).all()  # rows not written stay "not recorded"
    for i, a in enumerate(series.arrays):  # every robot's array is its own memory
        for b in series.arrays[i + 1 :]:
            assert not np.shares_memory(a, b)
    if spill is not None:
        spill.close()


def test_values_that_are_not_one_vector_each_are_assigned_as_numpy_does() -> None:
    sizes = [3, 3, 4]
    series = _TeamSeries(np.full, 3, sizes)
    series.write(0, [1.5, np.arange(3.0), np.ones((1, 4))])  # a scalar, a (1, 4) row
    np.testing.assert_array_equal(series.arrays[0][0], [1.5, 1.5, 1.5])
    np.testing.assert_array_equal(series.arrays[1][0], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(series.arrays[2][0], np.ones(4))
    with pytest.raises(ValueError):  # a wrong length: numpy's broadcasting error
        series.write(1, [np.zeros(3), np.zeros(4), np.zeros(3)])
    with pytest.raises(ValueError):  # one value per robot
        series.write(2, [np.zeros(3), np.zeros(3)])


def test_rows_of_one_block_are_recorded_as_the_list_holds_them() -> None:
    """TeamRows (a plant's state as the rows of one block) record as the same arrays given
    one by one; a list whose entries were replaced after it was made records what it holds."""
    from mobman.world.plant import TeamRows

    rng = np.random.default_rng(4)
    n, s, N = 5, 6, 3
    series = _TeamSeries(np.full, N, [s] * n)
    block = rng.standard_normal((n, s))
    series.write(0, TeamRows(block, list(block)))
    tampered = TeamRows(block, list(block))
    tampered[2] = np.full(s, 7.0)
    series.write(1, tampered)
    series.write(2, TeamRows(np.zeros((n + 1, s)), list(block)))  # not its rows' block
    for i, a in enumerate(series.arrays):
        np.testing.assert_array_equal(a[0], block[i])
        np.testing.assert_array_equal(a[1], np.full(s, 7.0) if i == 2 else block[i])
        np.testing.assert_array_equal(a[2], block[i])
