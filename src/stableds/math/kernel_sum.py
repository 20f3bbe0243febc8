"""Sums of isotropic Gaussian kernels, truncated at a cut-off radius with a proven bound.

The full sum over M centres p_m with widths h_m,

    S(x) = Σ_m exp(−‖x − p_m‖² / 2h_m²),

costs M kernel evaluations per point. Its truncation at c widths,

    S_c(x) = Σ_m max(0, exp(−‖x − p_m‖² / 2h_m²) − e^(−c²/2)),

only has terms from the centres with ‖x − p_m‖ < c·h_m, and is continuous (each term falls
to zero on the sphere ‖x − p_m‖ = c·h_m). Every term of S_c is at most e^(−c²/2) below the
term of S (inside the cut-off it is lowered by exactly that, outside S's term is itself
below it), so

    0 ≤ S(x) − S_c(x) ≤ M·e^(−c²/2)  for every x.

:func:`kernel_sum_index` picks c from a ``tolerance`` δ on that difference, c =
√(2 ln(M/δ)), so that M·e^(−c²/2) = δ. The centres that can reach x are found with a
uniform grid per band of cut-off radii (radii within a factor of 2 share a band; each band's
cells are half its largest radius wide): every (cell, centre) pair whose cut-off ball meets
the cell is listed once when the index is built, and a point looks up its cell in each band.
Above ``GRID_MAX_DIMS`` dimensions the grid is not built and every centre is evaluated (the
same S_c, at the full cost).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product

import numpy as np

#: Most dimensions the grid is built for (a cut-off ball meets up to 5^d cells of its band).
GRID_MAX_DIMS = 3
#: Cells per largest cut-off radius of a band (finer cells: fewer wasted candidates, more
#: (cell, centre) pairs).
GRID_SPLIT = 2
#: Fewest centres for which one point looks up its cells instead of evaluating every centre
#: (below, the one product over every centre costs less than the cell look-up).
ONE_POINT_GRID_MIN = 1000
#: Fewest points of a batch that look up their cells (below, every centre is evaluated).
BATCH_GRID_MIN = 8


@dataclass(frozen=True, eq=False)
class KernelGrid:
    """The (cell, centre) table of a :class:`KernelSumIndex`, L bands in d dimensions.

    A point x lies in band l's cell q_l = ⌊x·``scale``_l + ``shift``_l⌋ (integer coordinates,
    (L, d) for all bands at once). For batches, q_l is clipped to [0, ``extent``_l − 1] (the
    border cells hold no centre) and keyed Σ_i q_l,i·``stride``_l,i + ``offset``_l; ``keys``
    (sorted, unique) index columns ``ptr[j]:ptr[j + 1]`` of ``centres`` (the centres'
    coordinates and 1/2h², (d + 1, E)). For one point, ``table`` maps (l, q_l,1, …, q_l,d)
    to the same entries as a slice of ``rows`` (no clipping: a cell not listed holds no
    centre).
    """

    scale: np.ndarray         # (L, 1): 1 / cell size of each band
    shift: np.ndarray         # (L, d)
    extent: np.ndarray        # (L, d)
    stride: np.ndarray        # (L, d)
    offset: np.ndarray        # (L,)
    keys: np.ndarray          # (n_cells,)
    ptr: np.ndarray           # (n_cells + 1,)
    centres: np.ndarray       # (d + 1, E)
    rows: np.ndarray          # (E, d + 2): :attr:`KernelSumIndex.rows` of each entry's centre
    table: dict

    def cells(self, X: np.ndarray) -> np.ndarray:
        """Integer cell coordinates (as floats) of the points X (n, d) in every band, (n, L, d)."""
        q = X[:, None, :] * self.scale
        q += self.shift
        return np.floor(q, out=q)

    def cell_keys(self, X: np.ndarray) -> np.ndarray:
        """Keys of the cells that hold the points X (n, d) in every band, shape (n, L)."""
        q = self.cells(X)
        np.maximum(q, 0.0, out=q)
        np.minimum(q, self.extent - 1.0, out=q)
        q *= self.stride
        keys = q.sum(axis=2)
        keys += self.offset
        return keys


@dataclass(frozen=True, eq=False)
class KernelSumIndex:
    """The centres, widths and cut-off of a truncated kernel sum S_c (module docstring).

    Attributes
    ----------
    points : ndarray (M, d)
    inv : ndarray (M,)
        1 / 2h_m².
    rows : ndarray (M, d + 2)
        [2p_m/2h_m², −1/2h_m², −‖p_m‖²/2h_m²]: the exponent −‖x − p_m‖²/2h_m² is
        rows @ [x, ‖x‖², 1] (the one-point path; exact up to rounding of order
        ε·‖x‖²/h_m², which is why points are best given relative to a centre of the data).
    cutoff : float
        c: terms reach ‖x − p_m‖ < c·h_m.
    floor, log_floor : float
        e^(−c²/2), the amount each term is lowered by (M·floor = ``tolerance``), and −c²/2.
    tolerance : float
        The bound δ on S − S_c.
    grid : KernelGrid or None
        None: every centre is evaluated (d > ``GRID_MAX_DIMS``).
    """

    points: np.ndarray
    inv: np.ndarray
    rows: np.ndarray
    cutoff: float
    floor: float
    log_floor: float
    tolerance: float
    grid: KernelGrid | None


def kernel_sum_index(points: np.ndarray, widths: np.ndarray, *, tolerance: float
                     ) -> KernelSumIndex:
    """Build the index of S_c with S − S_c ≤ ``tolerance`` everywhere (module docstring).

    Parameters
    ----------
    points : ndarray (M, d)
    widths : ndarray (M,)
        h_m > 0.
    tolerance : float
        δ > 0, the largest S(x) − S_c(x); c = √(2 ln(M/δ)) (0 if M ≤ δ).

    Returns
    -------
    KernelSumIndex

    Raises
    ------
    ValueError
        If the shapes disagree, a width is not positive and finite, or ``tolerance`` is not
        a positive number.
    """
    points = np.ascontiguousarray(points, dtype=float)
    widths = np.asarray(widths, dtype=float)
    if points.ndim != 2 or widths.shape != (points.shape[0],):
        raise ValueError(f"points must be (M, d) and widths (M,); got {points.shape} and "
                         f"{widths.shape}. Pass one width per point.")
    if not np.all(np.isfinite(widths) & (widths > 0)):
        raise ValueError("widths must be positive and finite; got min "
                         f"{widths.min() if widths.size else None!r}.")
    if not (isinstance(tolerance, (int, float)) and math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance must be a positive number; got {tolerance!r}.")
    M, d = points.shape
    cutoff = math.sqrt(2.0 * math.log(M / tolerance)) if M > tolerance else 0.0
    floor = math.exp(-0.5 * cutoff ** 2)
    inv = 0.5 / widths ** 2
    rows = np.column_stack([2.0 * inv[:, None] * points, -inv,
                            -inv * np.sum(points * points, axis=1)])
    grid = None
    if M and d <= GRID_MAX_DIMS and cutoff > 0:
        grid = _build_grid(points, inv, rows, cutoff * widths)
    return KernelSumIndex(points=points, inv=inv, rows=rows, cutoff=cutoff, floor=floor,
                          log_floor=-0.5 * cutoff ** 2, tolerance=float(tolerance), grid=grid)


def _build_grid(points: np.ndarray, inv: np.ndarray, rows: np.ndarray, radii: np.ndarray
                ) -> KernelGrid:
    M, d = points.shape
    r0 = float(radii.min())
    band = np.maximum(np.floor(np.log2(radii / r0)).astype(int), 0)
    band += radii >= r0 * 2.0 ** (band + 1)          # rounding of log2: r < r0·2^(band+1)
    L = int(band.max()) + 1
    size = r0 * 2.0 ** (np.arange(L) + 1) / GRID_SPLIT   # a radius < GRID_SPLIT cells
    origin = points.min(axis=0)
    steps = np.array(list(product(range(2 * GRID_SPLIT + 1), repeat=d)), dtype=float)
    low = np.zeros((L, d))
    extent = np.ones((L, d))
    found = []
    for b in range(L):
        members = np.flatnonzero(band == b)
        if members.size == 0:
            continue
        s, p, r = size[b], points[members], radii[members]
        first = np.floor((p - r[:, None] - origin) / s)          # (m, d)
        cell = first[:, None, :] + steps[None]                   # (m, S, d)
        # Distance from each centre to each cell's box, widened by a rounding margin so that
        # a point the query rounds into a neighbouring cell still finds its centres.
        box_lo = origin + cell * s - 1e-9 * s
        gap = np.maximum(np.maximum(box_lo - p[:, None], p[:, None] - (box_lo + s * (1 + 2e-9))),
                         0.0)
        meets = np.einsum("msd,msd->ms", gap, gap) <= (r * (1 + 1e-9))[:, None] ** 2
        m_idx, s_idx = np.nonzero(meets)
        cells = cell[m_idx, s_idx]
        low[b] = cells.min(axis=0) - 1.0                          # a free border cell below
        extent[b] = cells.max(axis=0) - low[b] + 2.0              # ... and above
        found.append((b, cells, members[m_idx]))
    stride = np.ones((L, d))
    for i in range(d - 2, -1, -1):
        stride[:, i] = stride[:, i + 1] * extent[:, i + 1]
    offset = np.concatenate([[0.0], np.cumsum(np.prod(extent, axis=1))[:-1]])
    keys = np.concatenate([((cells - low[b]) * stride[b]).sum(axis=1) + offset[b]
                           for b, cells, _ in found])
    owner = np.concatenate([o for _, _, o in found])
    tuples = np.concatenate([np.column_stack([np.full(len(c), b), c - low[b]])
                             for b, c, _ in found])
    order = np.lexsort((owner, keys))
    keys, owner, tuples = keys[order], owner[order], tuples[order]
    uniq, first_row = np.unique(keys, return_index=True)
    ptr = np.append(first_row, len(keys))
    centres = np.ascontiguousarray(np.vstack([points[owner].T, inv[owner]]))
    table = {tuple(t): slice(a, z) for t, a, z in zip(
        tuples[first_row].astype(int).tolist(), ptr[:-1].tolist(), ptr[1:].tolist(),
        strict=True)}
    scale = (1.0 / size)[:, None]
    return KernelGrid(scale=scale, shift=-origin * scale - low, extent=extent, stride=stride,
                      offset=offset, keys=uniq, ptr=ptr, centres=centres,
                      rows=np.ascontiguousarray(rows[owner]), table=table)


def truncated_terms(z: np.ndarray, index: KernelSumIndex) -> np.ndarray:
    """The terms max(0, e^z − e^(−c²/2)) of S_c from the exponents z = −‖x − p‖²/2h², as
    e^max(z, −c²/2) − e^(−c²/2) (0 up to rounding of e^(−c²/2) beyond the cut-off)."""
    t = np.maximum(z, index.log_floor)
    np.exp(t, out=t)
    t -= index.floor
    return t


def truncated_sum(z: np.ndarray, index: KernelSumIndex) -> float:
    """Σ of :func:`truncated_terms` over the exponents z (1-D): the exponentials of only the
    z above −c²/2 (the others add 0), less e^(−c²/2) for each."""
    inside = z[z > index.log_floor]
    # the few exponentials summed as floats (no reduction call)
    return max(sum(np.exp(inside, out=inside).tolist()) - index.floor * len(inside), 0.0)


def kernel_sums(X: np.ndarray, index: KernelSumIndex) -> np.ndarray:
    """S_c(x) for every row of X (n, d), shape (n,); 0 ≤ S − S_c ≤ ``index.tolerance``.

    The same values (up to rounding) whichever centres are evaluated: a centre beyond its
    cut-off adds exactly 0."""
    X = np.asarray(X, dtype=float)
    n, d = X.shape
    grid = index.grid
    if grid is None or n < BATCH_GRID_MIN:
        # the exponents from the index's rows, as in kernel_sum_one (‖p_m‖² is not recomputed)
        z = np.column_stack([X, np.einsum("ij,ij->i", X, X), np.ones(n)]) @ index.rows.T
        np.minimum(z, 0.0, out=z)
        return truncated_terms(z, index).sum(axis=1)
    keys = grid.cell_keys(X).ravel()
    pos = np.minimum(np.searchsorted(grid.keys, keys), len(grid.keys) - 1)
    hit = grid.keys[pos] == keys
    cell = pos[hit]
    start = grid.ptr[cell]
    count = grid.ptr[cell + 1] - start
    total = int(count.sum())
    if total == 0:
        return np.zeros(n)
    rows = np.repeat(np.flatnonzero(hit) // grid.scale.shape[0], count)
    at = np.repeat(start - (np.cumsum(count) - count), count)
    at += np.arange(total)
    centres = np.take(grid.centres, at, axis=1)                  # (d + 1, pairs)
    diff = np.take(np.ascontiguousarray(X.T), rows, axis=1)
    diff -= centres[:d]
    z = np.einsum("ij,ij->j", diff, diff)
    z *= -centres[d]
    return np.bincount(rows, truncated_terms(z, index), minlength=n)


def kernel_sum_one(x: np.ndarray, index: KernelSumIndex) -> float:
    """S_c(x) for one point x (d,): :func:`kernel_sums` with the fewest array operations.

    Below ``ONE_POINT_GRID_MIN`` centres every centre is evaluated (one product and the
    terms), which costs less than finding the cells; above, the centres of x's cells."""
    grid = index.grid
    v = np.concatenate((x, (x.dot(x), 1.0)))
    if grid is None or len(index.inv) < ONE_POINT_GRID_MIN:
        return truncated_sum(index.rows.dot(v), index)
    table = grid.table
    hits = [table[key] for key in ((band, *q) for band, q in
                                   enumerate(grid.cells(x[None, :])[0].tolist()))
            if key in table]
    if not hits:
        return 0.0
    block = (grid.rows[hits[0]] if len(hits) == 1
             else np.concatenate([grid.rows[h] for h in hits]))
    return truncated_sum(block.dot(v), index)
