"""A uniform grid over points in the plane: which points may lie within a reach of a place. Pure.

At scale (issue 14) a robot perceives only the bodies within its perception range, so the runtime
need not hand every agent every other robot: :class:`Grid` buckets the positions once per period
in square cells of the reach, and :meth:`Grid.within` gives the points of the 3 x 3 cells around a
place that lie within the reach of it in x and in y: a superset of those within the reach, in
their input order (order decides ties downstream), found in time independent of the number of
points at a fixed density.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["Grid"]


class Grid:
    """Points (x, y) (m) bucketed in square cells of side ``reach`` (m, > 0).

    A point with a non-finite coordinate is near every place (it cannot be placed in a cell).
    """

    def __init__(self, points: Sequence[tuple[float, float]], reach: float) -> None:
        if not (math.isfinite(reach) and reach > 0):
            raise ValueError(f"grid reach must be a positive number of metres, got {reach!r}")
        self.reach = reach
        self._side = reach * (1 + 1e-6)
        """m: a cell's side, a little more than the reach so that rounding cannot lose a point."""
        self.count = len(points)
        self._cells: dict[tuple[int, int], list[int]] = {}
        self._loose: list[int] = []
        self._around: dict[tuple[int, int], list[int]] = {}
        """Cell → :meth:`_candidates` of it, as they are asked for."""
        self._xs = [x for x, _ in points]
        self._ys = [y for _, y in points]
        for i, (x, y) in enumerate(points):
            if math.isfinite(x) and math.isfinite(y):
                self._cells.setdefault((math.floor(x / self._side), math.floor(y / self._side)), []).append(i)
            else:
                self._loose.append(i)

    def within(self, x: float, y: float) -> list[int]:
        """Indices, ascending, of the points within ``reach`` (m) of (``x``, ``y``) (m) in x and in y
        (a square around it, which holds the disc), and of those not finite; every index when the
        place is not finite."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return list(range(self.count))
        cell = (math.floor(x / self._side), math.floor(y / self._side))
        candidates = self._around.get(cell)
        if candidates is None:
            candidates = self._around[cell] = self._candidates(*cell)
        xs, ys, reach = self._xs, self._ys, self.reach
        low_x, high_x, low_y, high_y = x - reach, x + reach, y - reach, y + reach
        found = [k for k in candidates if low_x <= xs[k] <= high_x and low_y <= ys[k] <= high_y]
        if self._loose:
            found = sorted(found + self._loose)
        return found

    def _candidates(self, column: int, row: int) -> list[int]:
        """Indices, ascending, of the finite points in the 3 x 3 cells around cell (``column``, ``row``)
        (found once per cell: the places asked about in one cell share them)."""
        cells = self._cells
        found: list[int] = []
        for i in (column - 1, column, column + 1):
            for j in (row - 1, row, row + 1):
                found += cells.get((i, j), ())
        found.sort()
        return found
