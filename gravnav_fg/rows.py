"""Estimates and keyframe data recorded epoch by epoch, in fixed-shape numpy columns.

An online estimator records a row per epoch for as long as it runs (a day at 1 Hz is 86 400
rows). :class:`Column` stores one quantity in blocks of :data:`BLOCK` rows, so that a row costs
its numbers only (no Python object per row or per value) and reading the newest rows copies
only the blocks that hold them; :class:`RowTable` is a set of columns filled row by row.
"""

import numpy as np

#: Rows per storage block.
BLOCK = 4096


class Column:
    """A growing column of values of one shape and dtype: ``append``, ``len``, ``column[i]``
    (an integer, negative from the end), :meth:`tail` and ``np.asarray(column)`` (all rows).

    Parameters
    ----------
    shape : tuple of int
        Shape of one row's value (``()`` for a scalar).
    dtype : numpy dtype
    """

    def __init__(self, shape=(), dtype=float):
        self.shape, self.dtype = tuple(shape), np.dtype(dtype)
        self._blocks = []
        self._n = 0

    def __len__(self):
        return self._n

    def append(self, value):
        """Add a row (anything that broadcasts to the row shape)."""
        i = self._n % BLOCK
        if i == 0:
            self._blocks.append(np.empty((BLOCK, *self.shape), self.dtype))
        self._blocks[-1][i] = value
        self._n += 1

    def __getitem__(self, i):
        j = i + self._n if i < 0 else i
        if not 0 <= j < self._n:
            raise IndexError(f"row {i} of a column of {self._n}")
        return self._blocks[j // BLOCK][j % BLOCK]

    def tail(self, start=0):
        """The rows from ``start`` on (negative: from the end), an array (rows, *shape)."""
        start = max(0, self._n + start) if start < 0 else min(start, self._n)
        first = start // BLOCK
        blocks = self._blocks[first:]
        if not blocks:
            return np.empty((0, *self.shape), self.dtype)
        return np.concatenate(blocks)[start - first * BLOCK:self._n - first * BLOCK]

    def __array__(self, dtype=None, copy=None):
        rows = self.tail()
        return rows if dtype is None else rows.astype(dtype)


class RowTable:
    """A table of rows with fixed column shapes.

    Parameters
    ----------
    **shapes : tuple of int
        Column name -> shape of one row's value (``()`` for a scalar).
    """

    def __init__(self, **shapes):
        self.shapes = {name: tuple(shape) for name, shape in shapes.items()}
        self._columns = {name: Column(shape) for name, shape in self.shapes.items()}

    def __len__(self):
        return len(next(iter(self._columns.values()))) if self._columns else 0

    def append(self, **values):
        """Add a row; every column's value must be given (anything that broadcasts to its shape)."""
        if values.keys() != self.shapes.keys():
            raise ValueError(f"a row needs the columns {sorted(self.shapes)}, got {sorted(values)}")
        for name, value in values.items():
            self._columns[name].append(value)

    def columns(self, start=0):
        """{column: array (rows, *shape)} of the rows from ``start`` on (negative: from the end)."""
        return {name: column.tail(start) for name, column in self._columns.items()}
