"""Separation of vehicles on ground truth: every pair closer than a distance, the minimum
separation, and a monitor that turns pair distances into encounter events. Pure (numpy only):
no I/O, no clock; the caller passes the time and the positions.

Pairs within d are found on a uniform grid of cell size d: a pair closer than d lies in the same
or in adjacent cells, so each vehicle is compared only with the vehicles of its own cell and of
half of the 3^k - 1 neighbouring cells (each pair once). Cost O(n + pairs found) instead of
n (n - 1) / 2; below ~50 vehicles the plain all-pairs distance matrix is cheaper and is used.

An *encounter* of a pair starts when its distance drops below ``warn_distance`` and ends when it
rises above ``warn_distance + hysteresis`` (so a vehicle hovering at the threshold does not
flicker); one pass is one encounter, reported when it ends with its closest approach (time and
distance). It is a ``collision`` if the distance ever fell below ``collision_distance`` (the
monitor also reports that instant at once, for a caller that crashes the two vehicles), else a
``near_miss``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache

import numpy as np

BRUTE_FORCE_BELOW = 80  # vehicles; all-pairs (numpy) is cheaper than the grid below this
PYTHON_BELOW = 10  # vehicles; plain Python all-pairs is cheaper than numpy up to this


@cache
def _triu(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


@cache
def _half_offsets(k: int) -> np.ndarray:
    """Offsets o of the neighbour cells with o > 0 lexicographically (each pair of cells once)."""
    grids = np.stack(np.meshgrid(*([np.array([-1, 0, 1])] * k), indexing="ij"), -1).reshape(-1, k)
    keep = [o for o in grids.tolist() if next((v for v in o if v), 0) > 0]
    return np.array(keep, dtype=np.int64).reshape(-1, k)


def _check(positions: np.ndarray, d: float) -> np.ndarray:
    P = np.asarray(positions, dtype=float)
    if P.ndim != 2 or P.shape[1] not in (1, 2, 3):
        raise ValueError(f"positions must be an (n, 2) or (n, 3) array, got shape {P.shape}")
    if not (math.isfinite(d) and d > 0):
        raise ValueError(f"distance must be a positive number of metres, got {d!r}")
    if not np.all(np.isfinite(P)):
        raise ValueError("positions contain NaN or infinity; pass only vehicles with a position")
    return P


def pairs_within(positions: np.ndarray, d: float, method: str = "auto"
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (i, j), i < j, with |p_i - p_j| < d, and their distances.

    Returns (pairs (k, 2) int, distances (k,)) in no particular order. ``method``: "auto",
    "grid", "brute" or "python" (the latter three for tests and benchmarks).
    """
    P = _check(positions, d)
    n = P.shape[0]
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    if method == "auto" and n <= PYTHON_BELOW:
        return _python_pairs(P, d)
    if method == "brute" or (method == "auto" and n < BRUTE_FORCE_BELOW):
        i, j = _triu(n)
        diff = P[i] - P[j]
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        keep = dist < d
        return np.stack([i[keep], j[keep]], axis=1).astype(np.int64), dist[keep]
    if method == "python":
        return _python_pairs(P, d)
    if method not in ("auto", "grid"):
        raise ValueError(f"method must be auto, grid, brute or python, got {method!r}")
    return _grid_pairs(P, d)


def _python_pairs(P: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """All pairs in plain Python: for a handful of vehicles numpy's per-call cost dominates."""
    rows = P.tolist()
    n, k = len(rows), P.shape[1]
    d2 = d * d
    pairs, dist = [], []
    for i in range(n):
        p = rows[i]
        if k == 3:
            x, y, z = p
            for j in range(i + 1, n):
                q = rows[j]
                s = (x - q[0]) ** 2 + (y - q[1]) ** 2 + (z - q[2]) ** 2
                if s < d2:
                    pairs.append((i, j))
                    dist.append(math.sqrt(s))
        else:
            for j in range(i + 1, n):
                q = rows[j]
                s = sum((a - b) * (a - b) for a, b in zip(p, q, strict=True))
                if s < d2:
                    pairs.append((i, j))
                    dist.append(math.sqrt(s))
    return np.array(pairs, dtype=np.int64).reshape(-1, 2), np.array(dist, dtype=float)


TABLE_CELLS_PER_VEHICLE = 64  # a dense cell table when the grid is this small, else bisection


def _grid_pairs(P: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    n, k = P.shape
    cell = np.floor(P * (1.0 / d)).astype(np.int64)
    cell -= cell.min(axis=0) - 1  # >= 1: room for the -1 offsets
    ext = cell.max(axis=0) + 2
    cells = float(np.prod(ext.astype(float)))
    if cells > 2.0**62:  # absurd spread for d: fall back
        return pairs_within(P, d, method="brute")
    strides = [1] * k
    for a in range(k - 2, -1, -1):
        strides[a] = strides[a + 1] * int(ext[a + 1])
    key = cell[:, k - 1].copy()
    for a in range(k - 1):
        key += cell[:, a] * strides[a]
    itype = np.int32 if cells < 2.0**31 else np.int64  # smaller temporaries: faster
    key = key.astype(itype)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    Ps = np.take(P, order, axis=0)
    # candidates of sorted point p: the later points of its own cell's run, then the runs of
    # the forward neighbour cells (key offsets offs)
    offs = (_half_offsets(k) @ np.array(strides, dtype=np.int64)).astype(itype)
    targets = (skey[None, :] + offs[:, None]).ravel()
    if cells <= TABLE_CELLS_PER_VEHICLE * n + 4096:
        # dense table: cell key -> [first, last) of its run in the sorted order
        first = np.flatnonzero(np.concatenate([[True], skey[1:] != skey[:-1]]))
        last = np.append(first[1:], n)
        run_lo = np.zeros(int(cells), dtype=np.int32)
        run_hi = np.zeros(int(cells), dtype=np.int32)
        run_lo[skey[first]], run_hi[skey[first]] = first, last
        lo_n, hi_n = run_lo[targets], run_hi[targets]
        same_hi = run_hi[skey]
    else:
        lo_n = np.searchsorted(skey, targets, side="left")
        hi_n = np.searchsorted(skey, targets, side="right")
        same_hi = np.searchsorted(skey, skey, side="right")
    lo_all = np.concatenate([np.arange(1, n + 1, dtype=lo_n.dtype), lo_n])
    counts = np.concatenate([same_hi, hi_n]) - lo_all
    groups = np.flatnonzero(counts > 0)  # most neighbour cells are empty
    if groups.size == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    c = counts[groups]
    total = int(c.sum())
    a_rep = np.repeat(groups % n, c)
    b_rep = np.repeat(lo_all[groups] - np.cumsum(c) + c, c) + np.arange(total)
    diff = np.take(Ps, a_rep, axis=0) - np.take(Ps, b_rep, axis=0)
    dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    keep = np.flatnonzero(dist < d)
    ia, ib = order[a_rep[keep]], order[b_rep[keep]]
    return np.stack([np.minimum(ia, ib), np.maximum(ia, ib)], axis=1), dist[keep]


def min_separation(positions: np.ndarray, start: float = 1.0
                   ) -> tuple[float, tuple[int, int] | None]:
    """The exact minimum pairwise distance and its pair: grids of cell start, 2 start, ... until
    a pair is found (then it is the closest one). (inf, None) for fewer than two vehicles."""
    P = _check(positions, start)
    if P.shape[0] < 2:
        return math.inf, None
    span = float(np.ptp(P, axis=0).max()) if P.shape[0] else 0.0
    d = start
    while True:
        pairs, dist = pairs_within(P, d)
        if dist.size:
            k = int(np.argmin(dist))
            return float(dist[k]), (int(pairs[k, 0]), int(pairs[k, 1]))
        if d > 2.0 * span * math.sqrt(P.shape[1]) + 1.0:  # every pair is within d: coincident
            return 0.0, (0, 1)
        d *= 2.0


@dataclass(frozen=True)
class Encounter:
    """One pass of two vehicles closer than the warning distance."""

    kind: str  # "collision" or "near_miss"
    a: int  # vehicle ids, a < b
    b: int
    time: float  # of the closest approach [s]
    distance: float  # the closest approach [m]
    start: float  # first sample below the warning distance [s]
    end: float | None  # first sample back above it (+ hysteresis); None: still open at finish


@dataclass(frozen=True)
class Contact:
    """The first sample of an encounter below the collision distance (reported at once)."""

    a: int
    b: int
    time: float
    distance: float


@dataclass(frozen=True)
class Sample:
    """What one update saw."""

    time: float
    min_distance: float  # exact, or the smallest below the warning distance (see exact_min)
    min_pair: tuple[int, int] | None  # ids
    near: int  # pairs currently below the warning distance
    contacts: tuple[Contact, ...]  # encounters that became collisions at this sample
    ended: tuple[Encounter, ...]  # encounters that ended at this sample


@dataclass
class _Open:
    start: float
    time: float
    distance: float
    collided: bool = False


@dataclass
class SeparationMonitor:
    """Encounters of vehicle pairs from successive position samples (see the module docstring).

    ``update(t, positions, ids)`` once per physics tick with the vehicles to watch (e.g. only
    the airborne ones; ids default to 1..n in row order). ``exact_min`` makes every sample's
    min_distance exact (a widening grid search when no pair is within the warning distance);
    without it such a sample reports inf. It may change between updates (exact every k-th
    sample): the query of an exact sample starts near the last exact minimum. ``finish(t)``
    closes the encounters still open.
    """

    warn_distance: float
    collision_distance: float
    hysteresis: float = 0.05
    exact_min: bool = True
    near_misses: int = 0
    collisions: int = 0
    min_distance: float = math.inf  # over the whole run
    min_time: float | None = None
    min_pair: tuple[int, int] | None = None
    _open: dict[tuple[int, int], _Open] = field(default_factory=dict, repr=False)
    _last_min: float = field(default=math.inf, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.warn_distance) and self.warn_distance > 0):
            raise ValueError(f"warn_distance must be > 0 m, got {self.warn_distance!r}")
        if not (0 < self.collision_distance <= self.warn_distance):
            raise ValueError(
                f"collision_distance must be in (0, warn_distance = {self.warn_distance:g}] m, "
                f"got {self.collision_distance!r}")
        if not (math.isfinite(self.hysteresis) and self.hysteresis >= 0):
            raise ValueError(f"hysteresis must be >= 0 m, got {self.hysteresis!r}")

    def update(self, time: float, positions: np.ndarray,
               ids: Sequence[int] | np.ndarray | None = None) -> Sample:
        P = _check(positions, self.warn_distance)
        idv = np.arange(1, P.shape[0] + 1) if ids is None else np.asarray(ids)
        if idv.shape != (P.shape[0],):
            raise ValueError(f"{len(idv)} ids for {P.shape[0]} positions")
        reach = self.warn_distance + self.hysteresis
        # one grid pass: out to the reach of the encounters, or (exact_min) a little beyond the
        # last sample's minimum, where the closest pair almost surely still is
        query = reach
        if self.exact_min and math.isfinite(self._last_min):
            query = max(reach, 1.05 * self._last_min)
        pairs, dist = pairs_within(P, query)
        ida, idb = idv[pairs[:, 0]], idv[pairs[:, 1]]
        lo, hi = np.minimum(ida, idb).tolist(), np.maximum(ida, idb).tolist()
        inside = (dist < reach).tolist()
        seen: dict[tuple[int, int], float] = {
            (a, b): dk for a, b, dk, ok in zip(lo, hi, dist.tolist(), inside, strict=True) if ok}
        contacts: list[Contact] = []
        ended: list[Encounter] = []
        near = 0
        for key, dk in seen.items():
            enc = self._open.get(key)
            if enc is None:
                if dk >= self.warn_distance:
                    continue  # inside the hysteresis band without an open encounter
                enc = self._open[key] = _Open(time, time, dk)
            if dk < self.warn_distance:
                near += 1
            if dk < enc.distance:
                enc.time, enc.distance = time, dk
            if dk < self.collision_distance and not enc.collided:
                enc.collided = True
                contacts.append(Contact(key[0], key[1], time, dk))
        for key in [k for k in self._open if k not in seen]:
            ended.append(self._close(key, time))
        if dist.size:
            k = int(np.argmin(dist))
            smin, spair = float(dist[k]), (lo[k], hi[k])
        elif self.exact_min and P.shape[0] >= 2:
            smin, rows = min_separation(P, 2.0 * query)
            spair = None if rows is None else tuple(sorted((int(idv[rows[0]]),
                                                            int(idv[rows[1]]))))
        else:
            smin, spair = math.inf, None
        if self.exact_min or dist.size:  # an exact minimum: where the next query looks
            self._last_min = smin
        if smin < self.min_distance:
            self.min_distance, self.min_time, self.min_pair = smin, time, spair
        return Sample(time, smin, spair, near, tuple(contacts), tuple(ended))

    def _close(self, key: tuple[int, int], end: float | None) -> Encounter:
        enc = self._open.pop(key)
        kind = "collision" if enc.collided else "near_miss"
        if enc.collided:
            self.collisions += 1
        else:
            self.near_misses += 1
        return Encounter(kind, key[0], key[1], enc.time, enc.distance, enc.start, end)

    def open_pairs(self) -> list[tuple[int, int]]:
        """The pairs whose encounter is still under way (closer than the warning distance plus
        the hysteresis at the last update)."""
        return list(self._open)

    def finish(self, time: float | None = None) -> list[Encounter]:
        """Close every open encounter (end = None: the run ended during it)."""
        del time
        return [self._close(key, None) for key in list(self._open)]
