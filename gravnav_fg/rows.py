"""Estimates recorded epoch by epoch, in fixed-shape numpy columns.

An online estimator records a row per epoch for as long as it runs (a day at 1 Hz is 86 400
rows). :class:`RowTable` stores them in blocks of :data:`BLOCK` rows, so that a row costs its
numbers only (no Python object per row or per value) and reading the newest rows copies only
the blocks that hold them.
"""

import numpy as np

#: Rows per storage block.
BLOCK = 4096


class RowTable:
    """A table of rows with fixed column shapes.

    Parameters
    ----------
    **shapes : tuple of int
        Column name -> shape of one row's value (``()`` for a scalar).
    """

    def __init__(self, **shapes):
        self.shapes = {name: tuple(shape) for name, shape in shapes.items()}
        self._blocks = []
        self._n = 0

    def __len__(self):
        return self._n

    def append(self, **values):
        """Add a row; every column's value must be given (anything that broadcasts to its shape)."""
        if values.keys() != self.shapes.keys():
            raise ValueError(f"a row needs the columns {sorted(self.shapes)}, got {sorted(values)}")
        i = self._n % BLOCK
        if i == 0:
            self._blocks.append({name: np.empty((BLOCK, *shape)) for name, shape in self.shapes.items()})
        block = self._blocks[-1]
        for name, value in values.items():
            block[name][i] = value
        self._n += 1

    def columns(self, start=0):
        """{column: array (rows, *shape)} of the rows from ``start`` on (negative: from the end)."""
        start = max(0, self._n + start) if start < 0 else min(start, self._n)
        first = start // BLOCK
        blocks = self._blocks[first:]
        offset = start - first * BLOCK
        return {name: np.concatenate([b[name] for b in blocks])[offset:self._n - first * BLOCK] if blocks
                else np.empty((0, *shape)) for name, shape in self.shapes.items()}
