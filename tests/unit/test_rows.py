"""Column and RowTable against plain lists of rows, across block boundaries."""

import numpy as np
import pytest

from gravnav_fg.rows import BLOCK, Column, RowTable


def test_columns_equal_the_stacked_rows_from_any_start():
    rng = np.random.default_rng(0)
    table, rows = RowTable(t=(), cov=(2, 2)), []
    for i in range(2 * BLOCK + 7):
        row = {"t": float(i), "cov": rng.normal(size=(2, 2))}
        table.append(**row)
        rows.append(row)
    assert len(table) == len(rows)
    for start in (0, 1, BLOCK - 1, BLOCK, BLOCK + 3, 2 * BLOCK + 6, len(rows), len(rows) + 5, -1, -BLOCK - 2):
        got = table.columns(start)
        want = rows[start:]
        assert np.array_equal(got["t"], [r["t"] for r in want]), start
        assert got["cov"].shape == (len(want), 2, 2)
        assert np.array_equal(got["cov"], np.reshape([r["cov"] for r in want], (-1, 2, 2))), start


def test_empty_table_and_incomplete_rows():
    table = RowTable(t=(), v=(3,))
    assert table.columns()["v"].shape == (0, 3) and len(table) == 0
    with pytest.raises(ValueError, match="columns"):
        table.append(t=1.0)


def test_a_column_indexes_and_converts_as_the_list_of_its_values():
    rng = np.random.default_rng(1)
    pairs, counts = Column((2,)), Column((), np.int64)
    want_pairs, want_counts = rng.normal(size=(BLOCK + 5, 2)), rng.integers(0, 9, BLOCK + 5)
    for v, n in zip(want_pairs, want_counts):
        pairs.append(v)
        counts.append(n)
    assert len(pairs) == BLOCK + 5
    for i in (0, BLOCK - 1, BLOCK, BLOCK + 4, -1, -(BLOCK + 5)):
        assert np.array_equal(pairs[i], want_pairs[i]) and counts[i] == want_counts[i], i
    with pytest.raises(IndexError):
        pairs[BLOCK + 5]
    with pytest.raises(IndexError):
        pairs[-(BLOCK + 6)]
    assert np.array_equal(np.asarray(pairs), want_pairs) and np.asarray(counts).dtype == np.int64
    assert np.array_equal(np.asarray(counts), want_counts)
    assert np.array_equal(pairs.tail(BLOCK + 2), want_pairs[BLOCK + 2:])
    assert np.asarray(Column((3,))).shape == (0, 3)
