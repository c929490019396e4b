"""The exact, fast Betti-number engine: beta0 and beta1 of Vietoris-Rips complexes at a
small set of radii.

Why it is exact. beta0 counts the components of the graph of edges <= r (union-find).
beta1 of the flag complex at r only needs its edges and triangles (H1 of a complex
depends on its 2-skeleton): ``beta1 = #edges - #vertices + beta0 - rank(boundary_2)``
over GF(2), the field ripser uses by default. The rank is found by Gaussian elimination,
organised so that almost every step is a union-find operation:

* The edges of a spanning forest are zero in H1 (the quotient by a contractible forest).
  Every other edge starts as its own class ("alive").
* A triangle's row is the sum of the classes of its three edges; equal classes cancel
  and the zero class drops out. A row that reduces to one class kills it (class := 0);
  a row of two classes identifies them (one union). Each is one pivot of an exact
  elimination over GF(2); the number of alive classes drops by one. Re-applying a row
  already used is harmless (it reduces to nothing), so only coverage matters, not
  uniqueness.
* Rows of three classes are kept aside and re-reduced; whatever is left at the end goes
  to a plain sparse GF(2) elimination (:mod:`trainer.topology.gf2`).
* beta1 = (alive classes) - rank(leftover rows); the alive count is kept as a running
  total (edges of the radius, minus one per forest edge and per pivot).

Zero is absorbing: an edge in the zero class stays there. Bit 0 of a byte per edge
(``known_zero``) records it, so most class look-ups touch 1 byte, not the class forest;
a row with a known-zero edge is {visiting edge's root, the third edge's class}, decided
by one look-up (the visiting edge's root is kept while it visits). Bit 1 of the same
byte records that the edge visited all of its triangles at the current radius (cleared
at each radius), so a row's two other edges cost two byte loads for both questions.

Which rows must be looked at: a triangle all of whose edges are in the zero class is a
sum of rows already used, so it can be skipped. The kernel numbers the edges by (lower
vertex, level) and takes them in Z-order of their lower vertex a; an edge (a, b) still
outside the zero class visits its triangles until it joins the zero class, and every
triangle is visited from at most one edge that visited all of its triangles (sound: a
triangle no edge visits has all three edges in the zero class). Two orders make the
first triangle tried almost always the one that kills the edge:

* the cone: a's lower neighbour c by its shortest edge, when (a, c) is zero, is an apex
  whose neighbourhood is marked once; if b is a neighbour of c and (b, c) is zero, the
  triangle (a, b, c) kills (a, b) with no search (about two edges in three);
* otherwise the triangles (a, b, w) are tried with w among b's lower neighbours first
  (for w < a both other edges were visited before, so are mostly zero).

The witness rule skips most of the rest. If some vertex t < min(x, y, z) is adjacent to
all three vertices of a triangle (x, y, z), the tetrahedron (t, x, y, z) is in the flag
complex and the boundary of its boundary vanishes: the row of (x, y, z) is the sum of
the rows of (t, x, y), (t, x, z) and (t, y, z), whose least vertex t is smaller. By
induction on the least vertex, every triangle is then in the span of the rows used, as
long as each of those three is (used, all zero, or skipped by this same rule). The
witness tried is a's apex c (c < a < b): for an edge (a, b) with b in N(c), every
triangle (a, b, w) with w in N(c) and w > c is skipped (about half of the rows the
scans would apply on unions of two views). Only rows are skipped, never edges; an edge
that completes its visit has still looked at every triangle.

The radii are nested, so the state carries from one radius to the next: only the new
edges and triangles are added (a triangle of a smaller radius was used, or was all zero,
then). ``fresh`` computes each radius from scratch instead (a cross-check).

The result is independent of the processing order; only the speed depends on it. The
reference (:mod:`trainer.topology.reference`) checks it against ripser.py.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from trainer.topology.edges import (
    DEFAULT_RADII_M,
    EdgeSet,
    as_points,
    build_edges,
    check_radii,
)
from trainer.topology.gf2 import gf2_rank_rows3, sorted3
from trainer.topology.result import BettiNumbers
from trainer.topology.union_find import components_per_level, find, find_or_zero


@numba.njit(cache=True, inline="always")
def _apply_row(  # noqa: PLR0917 (compiled helper, positional arguments)
    cls: NDArray[np.int32], known_zero: NDArray[np.uint8], e0: int, e1: int, e2: int, zero: int
) -> tuple[int, int, int, int]:
    """Reduce the row {e0, e1, e2} modulo the classes; apply it if it has <= 2 classes.

    Returns (number of classes, x, y, z) with the reduced classes (``zero`` where gone).
    """
    x = find_or_zero(cls, known_zero, e0, zero)
    y = find_or_zero(cls, known_zero, e1, zero)
    z = find_or_zero(cls, known_zero, e2, zero)
    if x == y:
        x = zero
        y = zero
    if x == z:
        x = zero
        z = zero
    if y == z:
        y = zero
        z = zero
    k = 0
    u = zero
    v = zero
    if x != zero:
        u = x
        k += 1
    if y != zero:
        if k == 0:
            u = y
        else:
            v = y
        k += 1
    if z != zero:
        if k == 0:
            u = z
        elif k == 1:
            v = z
        k += 1
    if k == 1:
        cls[u] = zero
        known_zero[u] |= 1
    elif k == 2:
        cls[u] = v
    return k, x, y, z


@numba.njit(cache=True, nogil=True)
def _group_by_lower_vertex(
    n: int, lo: NDArray[np.int32], hi: NDArray[np.int32], starts: NDArray[np.int64], n_levels: int
) -> tuple[NDArray[np.int64], NDArray[np.uint32], NDArray[np.uint32]]:
    """The kernel's own edge ids: grouped by (lower vertex a, level j), a group being
    ``gstart[a*L + j] .. gstart[a*L + j + 1]`` (so a's upper edges of all levels <= i are
    one range). Returns (gstart, newid: EdgeSet id -> own id, upper end of each own id),
    unsigned (ids < 2**31: indexing with them needs no negative-index fix-up)."""
    n_edges = lo.shape[0]
    gcount = np.zeros(n * n_levels + 1, np.int64)
    for lv in range(n_levels):
        for e in range(starts[lv * n], starts[(lv + 1) * n]):
            gcount[lo[e] * n_levels + lv + 1] += 1
    gstart = np.cumsum(gcount)
    fill = gstart[:-1].copy()
    newid = np.empty(n_edges, np.uint32)
    upper = np.empty(n_edges, np.uint32)
    for lv in range(n_levels):
        for e in range(starts[lv * n], starts[(lv + 1) * n]):
            key = lo[e] * n_levels + lv
            k = fill[key]
            fill[key] = k + 1
            newid[e] = k
            upper[k] = hi[e]
    return gstart, newid, upper


@numba.njit(cache=True, nogil=True)
def _betti_kernel(  # noqa: PLR0917 (compiled kernel, positional arguments)
    n: int,
    lo: NDArray[np.int32],
    hi: NDArray[np.int32],
    starts: NDArray[np.int64],
    n_levels: int,
    fresh: bool,
    witness: bool = True,
    row_capacity: int = 1024,
) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """(beta0, beta1) per level, and how many triangles the witness rule skipped; -1
    instead of that count when more than ``row_capacity`` rows of three classes had to
    be kept (the numbers are then not valid: run again with more room, as
    :func:`_betti_with_room` does).

    ``fresh``: every level from scratch; ``witness``: apply the witness rule (off only
    to cross-check it). The row buffer has a fixed size because an array variable
    reassigned inside the loops (a buffer grown on demand) makes numba count its
    references on every pass through them, which cost 4-10 % of the kernel's time."""
    n_edges = lo.shape[0]
    zero = n_edges
    nl = n_levels
    gstart, newid, upper = _group_by_lower_vertex(n, lo, hi, starts, nl)
    # vertex and edge ids as unsigned: indexing with them needs no negative-index fix-up
    lo_u = lo.view(np.uint32)

    vpar = np.arange(n, dtype=np.int32)
    vsize = np.ones(n, np.int32)
    ncomp = n
    cls = np.arange(n_edges + 1, dtype=np.int32)
    known_zero = np.zeros(n_edges + 1, np.uint8)
    known_zero[zero] = 1
    # marks of a's neighbourhood (fallback) and of the apex's neighbourhood (cone)
    # a's neighbourhood: (group stamp << 33) | (edge of level i << 32) | edge id
    mark = np.full(n, -1, np.int64)
    cur = 0
    astamp = np.full(n, -1, np.int32)
    ameid = np.empty(n, np.int32)
    acur = 0
    left = np.empty((max(row_capacity, 1), 3), np.int32)
    n_left = 0
    beta0 = np.empty(nl, np.int64)
    beta1 = np.empty(nl, np.int64)
    n_skipped = 0  # triangles skipped by the witness rule
    alive = 0  # edges of levels <= i minus the pivots so far (forest edges, rows of 1-2)

    for i in range(nl):
        # fresh: this radius from scratch (no classes inherited from the smaller radii)
        first_level = 0 if fresh else i
        if fresh:
            for v in range(n):
                vpar[v] = v
                vsize[v] = 1
            ncomp = n
            for e in range(n_edges + 1):
                cls[e] = e
                known_zero[e] = 0
            known_zero[zero] = 1
            n_left = 0
            alive = 0
        alive += starts[(i + 1) * n] - starts[first_level * n]
        # spanning forest (union by size): the first edge joining two components is zero
        for b in range(n):
            rb = find(vpar, b)  # the root of b's component, kept up to date
            for j in range(first_level, i + 1):
                for e in range(starts[j * n + b], starts[j * n + b + 1]):
                    ra = find(vpar, lo_u[e])
                    if ra != rb:
                        if vsize[ra] < vsize[rb]:
                            vpar[ra] = rb
                            vsize[rb] += vsize[ra]
                        else:
                            vpar[rb] = ra
                            vsize[ra] += vsize[rb]
                            rb = ra
                        ncomp -= 1
                        k = newid[e]
                        cls[k] = zero
                        known_zero[k] |= 1
                        alive -= 1

        # every edge (a, b) outside the zero class, by lower vertex a, visits its triangles
        # (the "visited all of its triangles" bits of the previous radius cleared first)
        for e in range(n_edges):
            known_zero[e] &= 1
        last_apex = -1
        for a in range(n):
            marked = False
            apex_state = 0  # 0: not chosen yet, 1: apex marked, 2: no apex
            lev_e = 0
            for kv in range(gstart[a * nl], gstart[a * nl + i + 1]):
                if known_zero[kv] & 1:
                    continue
                if find_or_zero(cls, known_zero, kv, zero) == zero:
                    known_zero[kv] |= 1
                    continue
                while gstart[a * nl + lev_e + 1] <= kv:
                    lev_e += 1
                b = upper[kv]
                if apex_state == 0:
                    # the apex c: a's lower neighbour by its shortest edge; N(c) is marked
                    # once for the group (kept for the next one). It cones (a, b) off
                    # when (a, c) is zero, and is the witness of the rule below always.
                    apex_state = 2
                    for j in range(i + 1):
                        p0 = starts[j * n + a]
                        if p0 < starts[j * n + a + 1]:
                            fac = newid[p0]
                            c = lo_u[p0]
                            if c != last_apex:
                                acur += 1
                                last_apex = c
                                # only c's upper neighbours: every vertex asked about
                                # (b > a > c, and w > c in the witness rule) is one
                                for f in range(gstart[c * nl], gstart[c * nl + i + 1]):
                                    w = upper[f]
                                    astamp[w] = acur
                                    ameid[w] = f
                            apex_state = 3
                            if find_or_zero(cls, known_zero, fac, zero) == zero:
                                apex_state = 1
                            break
                if apex_state == 1 and astamp[b] == acur:
                    # the triangle (a, b, c): (a, c) is zero; if (b, c) is too, kv dies
                    fcb = ameid[b]
                    if find_or_zero(cls, known_zero, fcb, zero) == zero:
                        r = find_or_zero(cls, known_zero, kv, zero)
                        cls[r] = zero
                        known_zero[r] |= 1
                        known_zero[kv] |= 1
                        alive -= 1
                        continue
                if not marked:
                    marked = True
                    cur += 1
                    for j in range(i + 1):
                        tag = (cur << 33) | (np.int64(j == i) << 32)
                        f0 = np.uint64(starts[j * n + a])
                        for f in range(f0, np.uint64(starts[j * n + a + 1])):
                            mark[lo_u[f]] = tag | newid[f]
                        for f in range(
                            np.uint64(gstart[a * nl + j]), np.uint64(gstart[a * nl + j + 1])
                        ):
                            mark[upper[f]] = tag | np.int64(f)
                # the triangles (a, b, w): b's lower neighbours first (w < a among
                # them: both other edges already visited, mostly zero), then the upper
                root = find_or_zero(cls, known_zero, kv, zero)  # not zero (checked above)
                # the witness rule: when the apex c (< a) is adjacent to b, a triangle
                # (a, b, w) with w in N(c), w > c, is the sum of three triangles with the
                # smaller least vertex c, so it can be skipped (see the module docstring)
                wit = witness and apex_state != 2 and astamp[b] == acur
                complete = True
                for side in range(2):
                    for j in range(i + 1):
                        if side == 0:
                            p0 = starts[j * n + b]
                            p1 = starts[j * n + b + 1]
                        else:
                            p0 = gstart[b * nl + j]
                            p1 = gstart[b * nl + j + 1]
                        for p in range(np.uint64(p0), np.uint64(p1)):  # (unsigned index)
                            if side == 0:
                                w = lo_u[p]
                                f2 = newid[p]
                            else:
                                w = upper[p]
                                f2 = np.int64(p)
                            mw = mark[w]
                            if (mw >> 33) != cur:
                                continue
                            if wit and astamp[w] == acur:  # (so w > c)
                                n_skipped += 1
                                continue
                            f1 = mw & 0xFFFFFFFF
                            if not fresh and lev_e < i and j < i and not (mw >> 32) & 1:
                                # all three edges old (the mark holds whether (a, w) is
                                # of level i): used at a smaller radius
                                continue
                            s1 = known_zero[f1]
                            s2 = known_zero[f2]
                            if (s1 | s2) & 2:
                                continue  # visited from another edge already
                            if (s1 | s2) & 1:
                                # the row is {root, class of the other edge}: no other look-up
                                y = find_or_zero(cls, known_zero, f2 if s1 & 1 else f1, zero)
                                if y == root:
                                    continue  # reduces to nothing
                                alive -= 1
                                if y == zero:
                                    cls[root] = zero
                                    known_zero[root] |= 1
                                    known_zero[kv] |= 1
                                    complete = False
                                    break
                                cls[root] = y  # two classes: one union
                                root = y
                                continue
                            k, x, y, z = _apply_row(cls, known_zero, kv, f1, f2, zero)
                            if k == 3:
                                x, y, z = sorted3(x, y, z)
                                if (n_left > 0 and left[n_left - 1, 0] == x
                                        and left[n_left - 1, 1] == y
                                        and left[n_left - 1, 2] == z):
                                    # the row last kept, in the same classes (a root now
                                    # was one then): it adds nothing to the rank
                                    continue
                                if n_left == left.shape[0]:
                                    return beta0, beta1, -1  # out of room: run again
                                left[n_left, 0] = x
                                left[n_left, 1] = y
                                left[n_left, 2] = z
                                n_left += 1
                                continue
                            if k > 0:
                                alive -= 1
                            root = find_or_zero(cls, known_zero, kv, zero)
                            if root == zero:
                                known_zero[kv] |= 1
                                complete = False
                                break
                        if not complete:
                            break
                    if not complete:
                        break
                if complete:
                    known_zero[kv] |= 2

        # re-reduce the rows of three classes until nothing changes
        changed = True
        while changed:
            changed = False
            m = 0
            for r in range(n_left):
                k, x, y, z = _apply_row(cls, known_zero, left[r, 0], left[r, 1], left[r, 2], zero)
                if k == 3:
                    left[m, 0] = x
                    left[m, 1] = y
                    left[m, 2] = z
                    m += 1
                elif k > 0:
                    changed = True
                    alive -= 1
            n_left = m
        beta0[i] = ncomp
        beta1[i] = alive - gf2_rank_rows3(left, n_left)
    return beta0, beta1, n_skipped


def _betti_with_room(  # noqa: PLR0917 (mirrors the kernel's arguments)
    n: int,
    lo: NDArray[np.int32],
    hi: NDArray[np.int32],
    starts: NDArray[np.int64],
    n_levels: int,
    fresh: bool,
    witness: bool = True,
    row_capacity: int | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """:func:`_betti_kernel` with room enough for its rows of three classes: it starts
    with ``row_capacity`` rows (default: one per 4 edges, at least 1024; pages never
    written cost no memory) and runs again with 4x more whenever they do not fit."""
    cap = max(1024, lo.shape[0] // 4) if row_capacity is None else max(1, row_capacity)
    while True:
        b0, b1, skipped = _betti_kernel(n, lo, hi, starts, n_levels, fresh, witness, cap)
        if skipped >= 0:
            return b0, b1, skipped
        cap *= 4


def _prepare(points_m: ArrayLike, radii_m: Sequence[float]) -> tuple[
    NDArray[np.float64], tuple[float, ...]
]:
    return as_points(points_m), check_radii(radii_m)


def compute_betti(
    points_m: ArrayLike, radii_m: Sequence[float] = DEFAULT_RADII_M
) -> BettiNumbers:
    """beta0 and beta1 of the Vietoris-Rips complex of ``points_m`` at each radius.

    ``points_m``: (N, 3) coordinates in metres (any real dtype; evaluated in float64).
    ``radii_m``: strictly increasing radii. An edge is in the complex at r when its length
    is <= r. Raises :class:`~trainer.topology.edges.InvalidCloudError` (a
    :class:`~trainer.errors.DataError`) for a wrongly shaped or non-finite cloud and
    :class:`~trainer.errors.ConfigError` for bad radii.
    """
    return _compute(points_m, radii_m, per_radius=False)


def compute_betti_per_radius(
    points_m: ArrayLike, radii_m: Sequence[float] = DEFAULT_RADII_M
) -> BettiNumbers:
    """The same numbers, each radius computed from scratch (a cross-check of the
    incremental elimination of :func:`compute_betti`; slower)."""
    return _compute(points_m, radii_m, per_radius=True)


def _compute(points_m: ArrayLike, radii_m: Sequence[float], *, per_radius: bool) -> BettiNumbers:
    """Shared body of :func:`compute_betti` (incremental over the radii) and
    :func:`compute_betti_per_radius` (each radius from scratch)."""
    pts, radii = _prepare(points_m, radii_m)
    return betti_of_edges(build_edges(pts, radii), per_radius=per_radius)


def betti_of_edges(edges: EdgeSet, *, per_radius: bool = False) -> BettiNumbers:
    """beta0 and beta1 at each radius of ``edges.radii_m`` from an edge set already built
    (:func:`~trainer.topology.edges.build_edges`, or the union of two prepared views)."""
    radii = edges.radii_m
    n = edges.n_points
    if n == 0:
        zeros = tuple(0 for _ in radii)
        return BettiNumbers(radii_m=radii, beta0=zeros, beta1=zeros, n_points=0)
    b0, b1, _ = _betti_with_room(n, edges.lo, edges.hi, edges.starts, len(radii), per_radius)
    return BettiNumbers(
        radii_m=radii,
        beta0=tuple(int(v) for v in b0),
        beta1=tuple(int(v) for v in b1),
        n_points=n,
    )


def compute_beta0(points_m: ArrayLike, radii_m: Sequence[float] = DEFAULT_RADII_M) -> tuple[
    int, ...
]:
    """beta0 alone (connected components per radius): a union-find over the edges."""
    pts, radii = _prepare(points_m, radii_m)
    n = int(pts.shape[0])
    if n == 0:
        return tuple(0 for _ in radii)
    edges = build_edges(pts, radii)
    return tuple(int(v) for v in components_per_level(n, edges.lo, edges.hi, _level_ends(edges)))


def _level_ends(edges: EdgeSet) -> NDArray[np.int64]:
    n = edges.n_points
    return np.asarray([edges.starts[(lv + 1) * n] for lv in range(len(edges.radii_m))], np.int64)
