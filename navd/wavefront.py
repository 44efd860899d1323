"""Chamfer wavefront planner: propagation from the goal, steepest descent, incremental repair.

Theory of operation
-------------------
*Field.*  The wavefront is the cost-to-goal of every cell over a boolean ``blocked`` grid
(True = cannot enter).  In 8-connected (octile) mode an axial step costs 1 and a diagonal step
costs sqrt(2); a diagonal step is allowed only when both orthogonal cells it passes are free (no
corner cutting, as in the Moving AI benchmarks and as a disc robot needs).  In 4-connected mode
(the paper's Manhattan wavefront) only axial steps exist.  Unreachable and blocked cells hold inf.

*Why two FIFO queues are an exact Dijkstra.*  Dijkstra pops labels in non-decreasing order.  A
cell pushed after popping label d gets key d + 1 (axial) or d + sqrt2 (diagonal).  Since popped
labels never decrease, the keys pushed into the "axial" FIFO never decrease, and the same holds
for the "diagonal" FIFO: each FIFO is sorted by construction.  The smallest pending key is
therefore at the front of one of the two queues, so popping the smaller front is exactly a
priority-queue pop, at O(1) instead of O(log n).  Stale entries (a cell improved after it was
queued) are skipped when their key exceeds the cell's current label.

*Floating point.*  Labels are sums of 1.0 and sqrt2 rounded at every step.  The field is the
unique fixpoint of ``D(v) = min_u fl(D(u) + c(u, v))``, ``D(goal) = 0`` (fl is monotone and every
step strictly increases a label, so the usual "smallest disagreeing label" argument gives
uniqueness).  Any algorithm that reaches that fixpoint yields the *same bits*, whatever its order
of work; this is why the incremental repair is bitwise equal to a full propagation.

*Path.*  From the start, step to the neighbour u minimising fl(D(u) + c); by the fixpoint equation
that value equals D(current), so the path's cost (the sum of its steps) equals D(start) up to the
rounding of a sum (Plan.cost is counted as axial steps + sqrt(2) * diagonal steps).  Ties keep
the previous direction (fewer turns for the step smoother), then a fixed neighbour order, so
paths are deterministic.

*Incremental repair* (newly blocked and newly freed cells, in one pass, exact).  The repair
orders its work by *floor buckets*: cells are taken bucket by bucket of floor(label), in any
order inside a bucket.  Every step costs at least 1, so a cell's supporters and improvers have
labels at most its own minus 1, i.e. lie in earlier buckets, and cells of one bucket can never
affect one another: bucket order is as good as exact order.  Children land one bucket ahead
(axial) or one or two (diagonal), so three rotating buckets hold them; unsorted seeds need only
a counting sort by floor.  The phases:

1. Invalidate.  A cell keeps its label iff some neighbour u still *supports* it: the edge u->v
   exists in the new grid, u is still valid, and fl(D(u) + c) == D(v).  Only the 3x3 around a
   newly blocked cell can lose a supporter or an edge directly; a cell that loses all support
   is invalidated (label inf), and the neighbours it supported become candidates.  Candidates
   are decided in bucket order, so all their possible supporters are decided already.  Valid
   cells keep an intact supporting chain to the goal, so their labels are still achievable,
   and blocking can only raise labels: they are final.  The invalidated cells are exactly the
   cells whose label rises.
2. Seed.  Each invalidated cell, and each cell where a new edge ends (a freed cell; in 8-mode
   also its axial neighbours, which a diagonal past it joins) gets min over its new-grid
   neighbours of fl(D(u) + c) if that is lower.
3. Lower.  Propagate from the seeds in bucket order, lowering labels only.  Every label is an
   upper bound that some path achieves, and every edge whose relaxation could still lower a
   label starts at a seeded or re-popped cell, so this ends at the fixpoint of the new grid.

The work is proportional to the cells whose label changes (plus their border), not to the map.
A repaired cell costs a few times a swept one, so when invalidation passes a fraction of the map
(``recompute_fraction``, default 0.2) the planner stops and propagates from scratch instead.

*Layout.*  Grids are flat arrays padded with one ring of blocked cells, so kernels need no bounds
checks; indices are int32.  Labels carry a sentinel, -inf on blocked cells: "nd < label" is then
false on them and a diagonal's corners are tested on labels already loaded, so the sweeps never
read the grid.  The public field turns the sentinel back into inf.  Kernels are compiled by
numba (``cache=True``; ``nogil`` so a caller may plan in a worker thread), and ``warm_up()``
compiles them all on a tiny grid at start-up.
"""

from __future__ import annotations

import enum
import math
from typing import Any
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = [
    "FailureKind",
    "PlanFailure",
    "Plan",
    "propagate",
    "descend",
    "plan",
    "nearest_free",
    "IncrementalPlanner",
    "warm_up",
]

SQRT2 = math.sqrt(2.0)
_INF = math.inf
_MAX_CELLS = 2**31 - 1  # int32 flat indices


# ---------------------------------------------------------------------------------------------
# Public types
# ---------------------------------------------------------------------------------------------


class FailureKind(enum.Enum):
    START_OFF_MAP = "start_off_map"
    GOAL_OFF_MAP = "goal_off_map"
    START_BLOCKED = "start_blocked"
    GOAL_BLOCKED = "goal_blocked"
    NO_PATH = "no_path"


@dataclass(frozen=True)
class PlanFailure:
    kind: FailureKind
    reason: str
    nearest_free: tuple[int, int] | None = None


@dataclass(frozen=True, eq=False)  # eq on an ndarray field would be ambiguous
class Plan:
    cells: np.ndarray  # (N, 2) int32 [iy, ix], start first, goal last (read-only)
    cost: float  # in cells: axial steps + sqrt(2) * diagonal steps


# ---------------------------------------------------------------------------------------------
# Kernels.  Flat padded grids: index = (iy + 1) * wp + (ix + 1); the border ring is blocked.
# Labels use a sentinel: -inf on blocked cells, so ``nd < dist[v]`` is false there and a
# diagonal's corners are tested on labels already loaded; no grid lookups in the hot loops.
# Hot loops index with uint64 (numba then skips the negative-index wrap-around select) and
# never reassign arrays (a reassigned array costs reference counting on every iteration), so
# queue growth happens in an outer loop.
# ---------------------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _grow_ring(qi, qk, head, tail):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    # Unwrap into a buffer twice as large; the caller restarts at head 0.
    cap = qi.shape[0]
    m = cap - 1
    ni = np.empty(cap * 2, np.int32)
    nk = np.empty(cap * 2, np.float64)
    for j in range(tail - head):
        ni[j] = qi[(head + j) & m]
        nk[j] = qk[(head + j) & m]
    return ni, nk


@njit(cache=True, nogil=True)
def _init_sentinel(blocked, dist, wp):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """-inf on blocked and border cells, inf (not reached yet) elsewhere."""
    h, w = blocked.shape
    ninf = -_INF
    for i in range(wp):
        dist[i] = ninf
        dist[(h + 1) * wp + i] = ninf
    for y in range(h):
        row = (y + 1) * wp
        dist[row] = ninf
        dist[row + w + 1] = ninf
        for x in range(w):
            dist[row + 1 + x] = ninf if blocked[y, x] else _INF


@njit(cache=True, nogil=True)
def _extract(dist, wp, out):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    # inner cells, with the sentinel turned back into inf, in one pass
    h, w = out.shape
    for y in range(h):
        row = (y + 1) * wp + 1
        for x in range(w):
            v = dist[row + x]
            out[y, x] = _INF if v == -_INF else v


@njit(cache=True, nogil=True)
def _sweep(dist, wp_, q1i, q1k, q2i, q2k, st, diag):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Two-FIFO Dijkstra over sentinel labels; st = [h1, t1, h2, t2].

    Returns 1 when a ring must grow (state saved in st), 0 when done.
    """
    s2 = SQRT2
    ninf = -_INF
    wp = np.uint64(wp_)
    one = np.uint64(1)
    m1 = q1i.shape[0] - 1
    m2 = q2i.shape[0] - 1
    h1 = st[0]
    t1 = st[1]
    h2 = st[2]
    t2 = st[3]
    status = 0
    while True:
        if t1 - h1 + 4 > m1 or t2 - h2 + 4 > m2:
            status = 1
            break
        if h2 < t2:
            k2 = q2k[h2 & m2]
            if h1 < t1:
                k1 = q1k[h1 & m1]
                if k2 < k1:
                    u = np.uint64(q2i[h2 & m2])
                    d = k2
                    h2 += 1
                else:
                    u = np.uint64(q1i[h1 & m1])
                    d = k1
                    h1 += 1
            else:
                u = np.uint64(q2i[h2 & m2])
                d = k2
                h2 += 1
        elif h1 < t1:
            u = np.uint64(q1i[h1 & m1])
            d = q1k[h1 & m1]
            h1 += 1
        else:
            break
        if d > dist[u]:
            continue  # stale: improved after it was queued
        nd = d + 1.0
        de = dist[u + one]
        dw = dist[u - one]
        dn = dist[u + wp]
        ds = dist[u - wp]
        if nd < de:
            v = u + one
            dist[v] = nd
            q1i[t1 & m1] = v
            q1k[t1 & m1] = nd
            t1 += 1
        if nd < dw:
            v = u - one
            dist[v] = nd
            q1i[t1 & m1] = v
            q1k[t1 & m1] = nd
            t1 += 1
        if nd < dn:
            v = u + wp
            dist[v] = nd
            q1i[t1 & m1] = v
            q1k[t1 & m1] = nd
            t1 += 1
        if nd < ds:
            v = u - wp
            dist[v] = nd
            q1i[t1 & m1] = v
            q1k[t1 & m1] = nd
            t1 += 1
        if diag:
            nd = d + s2
            fe = de != ninf
            fw = dw != ninf
            fn = dn != ninf
            fs = ds != ninf
            if fn & fe:
                v = u + wp + one
                if nd < dist[v]:
                    dist[v] = nd
                    q2i[t2 & m2] = v
                    q2k[t2 & m2] = nd
                    t2 += 1
            if fn & fw:
                v = u + wp - one
                if nd < dist[v]:
                    dist[v] = nd
                    q2i[t2 & m2] = v
                    q2k[t2 & m2] = nd
                    t2 += 1
            if fs & fe:
                v = u - wp + one
                if nd < dist[v]:
                    dist[v] = nd
                    q2i[t2 & m2] = v
                    q2k[t2 & m2] = nd
                    t2 += 1
            if fs & fw:
                v = u - wp - one
                if nd < dist[v]:
                    dist[v] = nd
                    q2i[t2 & m2] = v
                    q2k[t2 & m2] = nd
                    t2 += 1
    st[0] = h1
    st[1] = t1
    st[2] = h2
    st[3] = t2
    return status


@njit(cache=True, nogil=True)
def _propagate_sentinel(dist, wp, goal, diag):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Full field from ``goal`` into labels prepared by _init_sentinel."""
    cap = 4096
    q1i = np.empty(cap, np.int32)
    q1k = np.empty(cap, np.float64)
    q2i = np.empty(cap, np.int32)
    q2k = np.empty(cap, np.float64)
    st = np.zeros(4, np.int64)
    dist[goal] = 0.0
    q1i[0] = goal
    q1k[0] = 0.0
    st[1] = 1
    while _sweep(dist, wp, q1i, q1k, q2i, q2k, st, diag):
        if st[1] - st[0] + 4 > q1i.shape[0] - 1:
            q1i, q1k = _grow_ring(q1i, q1k, st[0], st[1])
            st[1] -= st[0]
            st[0] = 0
        if st[3] - st[2] + 4 > q2i.shape[0] - 1:
            q2i, q2k = _grow_ring(q2i, q2k, st[2], st[3])
            st[3] -= st[2]
            st[2] = 0


@njit(cache=True, nogil=True)
def _floor_sort(idx, keys):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """(idx, keys) reordered by non-decreasing floor(key), keys finite and >= 0: a counting
    sort (or a comparison sort when the keys are too spread for the counts to pay)."""
    n = keys.shape[0]
    if n == 0:
        return idx, keys
    lo = int(keys[0])
    hi = lo
    for j in range(n):
        b = int(keys[j])
        if b < lo:
            lo = b
        elif b > hi:
            hi = b
    if hi - lo > 4 * n + 1024:
        order = np.argsort(keys)
        return idx[order], keys[order]
    cnt = np.zeros(hi - lo + 1, np.int64)
    for j in range(n):
        cnt[int(keys[j]) - lo] += 1
    total = 0
    for b in range(hi - lo + 1):
        c = cnt[b]
        cnt[b] = total
        total += c
    oi = np.empty(n, idx.dtype)
    ok = np.empty(n, np.float64)
    for j in range(n):
        b = int(keys[j]) - lo
        p = cnt[b]
        cnt[b] = p + 1
        oi[p] = idx[j]
        ok[p] = keys[j]
    return oi, ok


@njit(cache=True, nogil=True)
def _ring8(wp):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    # the 8 neighbour offsets, axial first
    return (1, -1, wp, -wp, wp + 1, wp - 1, -wp + 1, -wp - 1)


@njit(cache=True, nogil=True)
def _invalidate(dist, mark, wp_, diag, goal, nb_idx, rings, inv, limit):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Phase 1 of the repair: every cell that lost all support gets label inf.

    Cells are decided bucket by bucket of floor(old label) (see the module docstring): the
    3x3 around the newly blocked cells (counting-sorted), then the children of invalidated
    cells, which land one or two buckets ahead, in three rotating buckets (rows of ``rings``).
    A cell is queued at most once (mark), so buckets of the grid's size suffice, and a queued
    cell's label is its key until it is popped.  Returns the number of invalidated cells
    (listed in inv), or -1 as soon as more than ``limit`` are (``mark`` is then left dirty: the
    caller recomputes everything).  ``mark`` is zero on entry and on a normal exit.
    """
    s2 = SQRT2
    ninf = -_INF
    wp = np.uint64(wp_)
    one = np.uint64(1)
    ring = _ring8(wp_)
    nbn = nb_idx.shape[0]
    si = np.empty(8 * nbn, np.int32)
    sk = np.empty(8 * nbn, np.float64)
    ns = 0
    for j in range(nbn):
        b = np.int64(nb_idx[j])
        for off in ring:  # the 3x3: lost supporters, and lost diagonals (they pass b's sides)
            w = b + off
            x = dist[w]
            if mark[w] or not (x >= 0.0 and x < _INF):
                continue
            mark[w] = 1
            si[ns] = w
            sk[ns] = x
            ns += 1
    si, sk = _floor_sort(si[:ns], sk[:ns])
    cnt = np.zeros(3, np.int64)
    ninv = 0
    hs = 0
    bucket = int(sk[0]) if ns > 0 else 0
    while ns > 0:
        r = bucket % 3
        ra = (bucket + 1) % 3  # axial children: floor(key + 1) is the next bucket
        ncur = cnt[r]
        i = 0
        while True:
            # this bucket's seeds, then its ring (children go to other rings: it cannot grow)
            if hs < ns and int(sk[hs]) == bucket:
                w = np.uint64(si[hs])
                hs += 1
            elif i < ncur:
                w = np.uint64(rings[r, i])
                i += 1
            else:
                break
            mark[w] = 0  # decided; only cells of later buckets can still be queued
            key = dist[w]
            if w == goal:
                continue
            # supported: a neighbour's label plus the step is exactly ours (blocked -inf and
            # invalidated inf never match)
            de = dist[w + one]
            dw = dist[w - one]
            dn = dist[w + wp]
            ds = dist[w - wp]
            if de + 1.0 == key or dw + 1.0 == key or dn + 1.0 == key or ds + 1.0 == key:
                continue
            if diag:
                fe = de != ninf
                fw = dw != ninf
                fn = dn != ninf
                fs = ds != ninf
                dne = dist[w + wp + one]
                dnw = dist[w + wp - one]
                dse = dist[w - wp + one]
                dsw = dist[w - wp - one]
                if (
                    (fn & fe and dne + s2 == key)
                    or (fn & fw and dnw + s2 == key)
                    or (fs & fe and dse + s2 == key)
                    or (fs & fw and dsw + s2 == key)
                ):
                    continue
            dist[w] = _INF
            inv[ninv] = w
            ninv += 1
            if ninv > limit:
                return -1
            # queue the cells w may have supported: their label is exactly ours plus the step
            nd = key + 1.0
            if de == nd and not mark[w + one]:
                mark[w + one] = 1
                rings[ra, cnt[ra]] = w + one
                cnt[ra] += 1
            if dw == nd and not mark[w - one]:
                mark[w - one] = 1
                rings[ra, cnt[ra]] = w - one
                cnt[ra] += 1
            if dn == nd and not mark[w + wp]:
                mark[w + wp] = 1
                rings[ra, cnt[ra]] = w + wp
                cnt[ra] += 1
            if ds == nd and not mark[w - wp]:
                mark[w - wp] = 1
                rings[ra, cnt[ra]] = w - wp
                cnt[ra] += 1
            if diag:
                nd = key + s2
                rd = int(nd) % 3
                if dne == nd and not mark[w + wp + one]:
                    mark[w + wp + one] = 1
                    rings[rd, cnt[rd]] = w + wp + one
                    cnt[rd] += 1
                if dnw == nd and not mark[w + wp - one]:
                    mark[w + wp - one] = 1
                    rings[rd, cnt[rd]] = w + wp - one
                    cnt[rd] += 1
                if dse == nd and not mark[w - wp + one]:
                    mark[w - wp + one] = 1
                    rings[rd, cnt[rd]] = w - wp + one
                    cnt[rd] += 1
                if dsw == nd and not mark[w - wp - one]:
                    mark[w - wp - one] = 1
                    rings[rd, cnt[rd]] = w - wp - one
                    cnt[rd] += 1
        cnt[r] = 0
        if cnt[0] + cnt[1] + cnt[2] > 0:
            bucket += 1
        elif hs < ns:
            bucket = int(sk[hs])
        else:
            break
    return ninv


@njit(cache=True, nogil=True)
def _seed(dist, mark, wp_, diag, goal, inv, ninv, nf_idx, cand):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Phase 2: the best label over its neighbours, where it improves, for every invalidated
    cell and every cell a new edge ends at: a freed cell (its own edges are relaxed when it is
    popped) and, in 8-mode, its axial neighbours (the ends of the diagonals that pass it).
    Returns the improved cells and labels in floor order."""
    s2 = SQRT2
    ninf = -_INF
    wp = np.uint64(wp_)
    one = np.uint64(1)
    ring = _ring8(wp_)
    if nf_idx.shape[0] == 0:
        cand = inv  # distinct already: no marks needed
        nc = ninv
    else:
        nc = 0
        for j in range(ninv):
            w = inv[j]
            mark[w] = 1
            cand[nc] = w
            nc += 1
    for j in range(nf_idx.shape[0]):
        f = np.int64(nf_idx[j])
        if not mark[f]:
            mark[f] = 1
            cand[nc] = f
            nc += 1
        if not diag:
            continue
        for off in ring[:4]:
            w = f + off
            if mark[w] or dist[w] == ninf:
                continue
            mark[w] = 1
            cand[nc] = w
            nc += 1
    si = np.empty(nc, np.int32)
    sk = np.empty(nc, np.float64)
    ns = 0
    for j in range(nc):
        w = np.uint64(cand[j])
        if nf_idx.shape[0]:
            mark[w] = 0
        if w == goal:
            continue
        t = dist[w]
        de = dist[w + one]
        dw = dist[w - one]
        dn = dist[w + wp]
        ds = dist[w - wp]
        # blocked neighbours are -inf: the ">= 0" tests keep them out of the minimum
        if de >= 0.0 and de + 1.0 < t:
            t = de + 1.0
        if dw >= 0.0 and dw + 1.0 < t:
            t = dw + 1.0
        if dn >= 0.0 and dn + 1.0 < t:
            t = dn + 1.0
        if ds >= 0.0 and ds + 1.0 < t:
            t = ds + 1.0
        if diag:
            fe = de != ninf
            fw = dw != ninf
            fn = dn != ninf
            fs = ds != ninf
            if fn & fe:
                x = dist[w + wp + one]
                if x >= 0.0 and x + s2 < t:
                    t = x + s2
            if fn & fw:
                x = dist[w + wp - one]
                if x >= 0.0 and x + s2 < t:
                    t = x + s2
            if fs & fe:
                x = dist[w - wp + one]
                if x >= 0.0 and x + s2 < t:
                    t = x + s2
            if fs & fw:
                x = dist[w - wp - one]
                if x >= 0.0 and x + s2 < t:
                    t = x + s2
        if t < dist[w]:
            dist[w] = t
            si[ns] = w
            sk[ns] = t
            ns += 1
    return _floor_sort(si[:ns], sk[:ns])


@njit(cache=True, nogil=True)
def _lower(dist, mark, wp_, diag, si, sk, rings):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Phase 3: lowering-only propagation from the seeds, bucket by bucket of floor(label).

    A bucket holds a cell at most once (mark = bucket % 3 + 1), so the label is read when the
    cell is popped; an entry whose cell has since moved to an earlier bucket is skipped.
    ``mark`` is zero on entry and on exit.
    """
    s2 = SQRT2
    ninf = -_INF
    wp = np.uint64(wp_)
    one = np.uint64(1)
    ns = si.shape[0]
    cnt = np.zeros(3, np.int64)
    hs = 0
    bucket = int(sk[0]) if ns > 0 else 0
    while ns > 0:
        r = bucket % 3
        ra = (bucket + 1) % 3
        ma = ra + 1
        ncur = cnt[r]
        i = 0
        while True:
            if hs < ns and int(sk[hs]) == bucket:
                u = np.uint64(si[hs])
                hs += 1
            elif i < ncur:
                u = np.uint64(rings[r, i])
                i += 1
                if mark[u] == r + 1:
                    mark[u] = 0
            else:
                break
            d = dist[u]
            if int(d) != bucket:
                continue  # lowered into an earlier bucket since it was queued
            nd = d + 1.0
            de = dist[u + one]
            dw = dist[u - one]
            dn = dist[u + wp]
            ds = dist[u - wp]
            # blocked cells are -inf: "nd < label" is false there
            if nd < de:
                v = u + one
                dist[v] = nd
                if mark[v] != ma:
                    mark[v] = ma
                    rings[ra, cnt[ra]] = v
                    cnt[ra] += 1
            if nd < dw:
                v = u - one
                dist[v] = nd
                if mark[v] != ma:
                    mark[v] = ma
                    rings[ra, cnt[ra]] = v
                    cnt[ra] += 1
            if nd < dn:
                v = u + wp
                dist[v] = nd
                if mark[v] != ma:
                    mark[v] = ma
                    rings[ra, cnt[ra]] = v
                    cnt[ra] += 1
            if nd < ds:
                v = u - wp
                dist[v] = nd
                if mark[v] != ma:
                    mark[v] = ma
                    rings[ra, cnt[ra]] = v
                    cnt[ra] += 1
            if diag:
                nd = d + s2
                rd = int(nd) % 3
                md = rd + 1
                fe = de != ninf
                fw = dw != ninf
                fn = dn != ninf
                fs = ds != ninf
                if fn & fe:
                    v = u + wp + one
                    if nd < dist[v]:
                        dist[v] = nd
                        if mark[v] != md:
                            mark[v] = md
                            rings[rd, cnt[rd]] = v
                            cnt[rd] += 1
                if fn & fw:
                    v = u + wp - one
                    if nd < dist[v]:
                        dist[v] = nd
                        if mark[v] != md:
                            mark[v] = md
                            rings[rd, cnt[rd]] = v
                            cnt[rd] += 1
                if fs & fe:
                    v = u - wp + one
                    if nd < dist[v]:
                        dist[v] = nd
                        if mark[v] != md:
                            mark[v] = md
                            rings[rd, cnt[rd]] = v
                            cnt[rd] += 1
                if fs & fw:
                    v = u - wp - one
                    if nd < dist[v]:
                        dist[v] = nd
                        if mark[v] != md:
                            mark[v] = md
                            rings[rd, cnt[rd]] = v
                            cnt[rd] += 1
        cnt[r] = 0
        if cnt[0] + cnt[1] + cnt[2] > 0:
            bucket += 1
        elif hs < ns:
            bucket = int(sk[hs])
        else:
            break


@njit(cache=True, nogil=True)
def _repair(dist, mark, wp, diag, goal, nb_idx, nf_idx, rings, inv, limit):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Exact in-place repair of sentinel labels after cells were blocked (nb_idx) and freed
    (nf_idx); see the module docstring.  rings (3, n) and inv (n): int32 scratch for the n
    cells of the padded grid (only the part used is touched).  Returns the number of
    invalidated cells, or -1 when more than ``limit`` would be: a full propagation is cheaper
    then, and the caller must recompute (labels and ``mark`` are left half-done)."""
    for j in range(nb_idx.shape[0]):
        dist[nb_idx[j]] = -_INF
    for j in range(nf_idx.shape[0]):
        dist[nf_idx[j]] = _INF  # free, not reached yet
    ninv = _invalidate(dist, mark, wp, diag, goal, nb_idx, rings, inv, limit)
    if ninv < 0:
        return -1
    si, sk = _seed(dist, mark, wp, diag, goal, inv, ninv, nf_idx, rings[0])
    _lower(dist, mark, wp, diag, si, sk, rings)
    return ninv


@njit(cache=True, nogil=True)
def _descend2d(field, blk, sy, sx, diag):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Steepest descent on 2-D arrays (any layout). Returns (cells, n_axial, n_diag, status).

    status 0: reached the goal (label 0); 1: start unreachable; 2: field has no descent.
    """
    h, w = field.shape
    dys = (0, 0, 1, -1, 1, 1, -1, -1)
    dxs = (1, -1, 0, 0, 1, -1, 1, -1)
    nk = 8 if diag else 4
    cap = 256
    out = np.empty((cap, 2), np.int32)
    y = sy
    x = sx
    cur = field[y, x]
    if not cur < _INF or blk[y, x]:
        return out[:0], 0, 0, 1
    out[0, 0] = y
    out[0, 1] = x
    n = 1
    pdy = 0
    pdx = 0
    nax = 0
    ndg = 0
    limit = h * w
    while cur > 0.0:
        if n > limit:
            return out[:n], nax, ndg, 2
        best = _INF
        by = -1
        bx = -1
        bk = -1
        for k in range(nk):
            dy = dys[k]
            dx = dxs[k]
            ny = y + dy
            nx = x + dx
            if ny < 0 or ny >= h or nx < 0 or nx >= w or blk[ny, nx]:
                continue
            if k >= 4:
                if blk[y + dy, x] or blk[y, x + dx]:
                    continue
                val = field[ny, nx] + SQRT2
            else:
                val = field[ny, nx] + 1.0
            if val < best or (val == best and dy == pdy and dx == pdx):
                best = val
                by = ny
                bx = nx
                bk = k
        if by < 0 or not field[by, bx] < cur:
            return out[:n], nax, ndg, 2
        if n == out.shape[0]:
            bigger = np.empty((2 * n, 2), np.int32)
            bigger[:n] = out
            out = bigger
        out[n, 0] = by
        out[n, 1] = bx
        n += 1
        if bk >= 4:
            ndg += 1
        else:
            nax += 1
        pdy = by - y
        pdx = bx - x
        y = by
        x = bx
        cur = field[y, x]
    return out[:n], nax, ndg, 0


@njit(cache=True, nogil=True)
def _nearest_free2d(blk, cy, cx):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Free cell minimising (d^2, iy, ix) from an in-bounds cell, by square rings."""
    h, w = blk.shape
    best = -1
    by = -1
    bx = -1
    rmax = max(h, w)
    for r in range(rmax + 1):
        if best >= 0 and r * r > best:
            break
        for dy in range(-r, r + 1):
            y = cy + dy
            if y < 0 or y >= h:
                continue
            edge = dy == -r or dy == r
            step = 1 if edge else 2 * r
            if r == 0:
                step = 1
            dx = -r
            while dx <= r:
                x = cx + dx
                if 0 <= x < w and not blk[y, x]:
                    d2 = dy * dy + dx * dx
                    if best < 0 or d2 < best or (d2 == best and (y < by or (y == by and x < bx))):
                        best = d2
                        by = y
                        bx = x
                dx += step
    return by, bx


# ---------------------------------------------------------------------------------------------
# Validation and padding
# ---------------------------------------------------------------------------------------------


def _check_blocked(blocked: object) -> np.ndarray:
    if not isinstance(blocked, np.ndarray):
        raise ValueError(f"blocked must be a numpy bool array, got {type(blocked).__name__}")
    if blocked.ndim != 2:
        raise ValueError(f"blocked must be 2-D [iy, ix], got {blocked.ndim}-D shape {blocked.shape}")
    if blocked.dtype != np.bool_:
        raise ValueError(f"blocked must have dtype bool (True = cannot enter), got {blocked.dtype}")
    h, w = blocked.shape
    if h == 0 or w == 0:
        raise ValueError(f"blocked must have at least one cell, got shape {blocked.shape}")
    if (h + 2) * (w + 2) > _MAX_CELLS:
        raise ValueError(f"grid {blocked.shape} is too large for int32 cell indices")
    if not (blocked.flags.c_contiguous and blocked.flags.writeable):
        # one byte a cell, cheap next to a plan, and it keeps the kernels to one array layout
        blocked = np.array(blocked, order="C")
    return blocked


def _check_connectivity(connectivity: object) -> int:
    if (
        not isinstance(connectivity, (int, np.integer))
        or isinstance(connectivity, (bool, np.bool_))
        or connectivity not in (4, 8)
    ):
        raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")
    return int(connectivity)


def _check_cell(cell: object, name: str) -> tuple[int, int]:
    try:
        seq: tuple[Any, ...] = tuple(cell)  # type: ignore[arg-type]  # any iterable; checked below
    except TypeError:
        raise ValueError(f"{name} must be an (iy, ix) pair of integers, got {cell!r}") from None
    if len(seq) != 2 or not all(
        isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) for v in seq
    ):
        raise ValueError(f"{name} must be an (iy, ix) pair of integers, got {cell!r}")
    return int(seq[0]), int(seq[1])


def _in_map(shape: tuple[int, int], cell: tuple[int, int]) -> bool:
    return 0 <= cell[0] < shape[0] and 0 <= cell[1] < shape[1]


def _pad(blocked: np.ndarray) -> np.ndarray:  # the planner's own grid copy, blocked border
    h, w = blocked.shape
    p = np.ones((h + 2, w + 2), np.bool_)
    p[1:-1, 1:-1] = blocked
    return p


def _sentinel_field(blocked2d: np.ndarray, goal: tuple[int, int] | None, diag: bool) -> np.ndarray:
    """Padded flat sentinel labels of the field from ``goal`` (none reached if the goal is
    None or blocked: nothing can reach it)."""
    h, w = blocked2d.shape
    wp = w + 2
    dist = np.empty((h + 2) * wp)
    _init_sentinel(blocked2d, dist, wp)
    if goal is not None and not blocked2d[goal]:
        _propagate_sentinel(dist, wp, (goal[0] + 1) * wp + goal[1] + 1, diag)
    return dist


def _inner(flat: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    return flat.reshape(h + 2, w + 2)[1:-1, 1:-1]


# ---------------------------------------------------------------------------------------------
# Public functions
# ---------------------------------------------------------------------------------------------


def propagate(blocked: np.ndarray, goal: tuple[int, int], connectivity: int = 8) -> np.ndarray:
    """Cost-to-goal of every cell (float64, [iy, ix]); inf where blocked or unreachable.

    A blocked goal gives an all-inf field.  Raises ValueError for bad input or a goal off the map.
    """
    blocked = _check_blocked(blocked)
    diag = _check_connectivity(connectivity) == 8
    goal = _check_cell(goal, "goal")
    if not _in_map(blocked.shape, goal):
        raise ValueError(f"goal {goal} is off the map of shape {blocked.shape}")
    dist = _sentinel_field(blocked, goal, diag)
    out = np.empty(blocked.shape, np.float64)
    _extract(dist, blocked.shape[1] + 2, out)
    return out


def _descend_checked(field: np.ndarray, blocked: np.ndarray, start: tuple[int, int],
                     diag: bool) -> tuple[np.ndarray, int, int]:
    cells, nax, ndg, status = _descend2d(field, blocked, start[0], start[1], diag)
    if status == 2:
        raise ValueError(
            f"field has no descent from {tuple(int(v) for v in cells[-1])}: "
            "it is not a wavefront of this grid and connectivity"
        )
    return cells, nax, ndg


def descend(
    field: np.ndarray, blocked: np.ndarray, start: tuple[int, int], connectivity: int = 8
) -> np.ndarray:
    """Steepest-descent path (N, 2) int32 [iy, ix] from start to the goal (the cell with cost 0).

    Empty (0, 2) when the start is blocked or unreachable.  ValueError for bad input, a start off
    the map, or a field that is not a wavefront of ``blocked``.
    """
    blocked = _check_blocked(blocked)
    diag = _check_connectivity(connectivity) == 8
    if not isinstance(field, np.ndarray) or field.dtype != np.float64 or field.shape != blocked.shape:
        raise ValueError(
            f"field must be a float64 array of shape {blocked.shape}, got "
            f"{getattr(field, 'dtype', type(field).__name__)} {getattr(field, 'shape', '')}"
        )
    start = _check_cell(start, "start")
    if not _in_map(blocked.shape, start):
        raise ValueError(f"start {start} is off the map of shape {blocked.shape}")
    cells, _, _ = _descend_checked(field, blocked, start, diag)
    return np.asarray(cells)


def nearest_free(blocked: np.ndarray, cell: tuple[int, int]) -> tuple[int, int] | None:
    """The free cell nearest to ``cell`` by Euclidean distance in cells; None if none is free.

    Ties go to the smallest iy, then the smallest ix.  ``cell`` may lie off the map.
    """
    blocked = _check_blocked(blocked)
    cy, cx = _check_cell(cell, "cell")
    if _in_map(blocked.shape, (cy, cx)):
        y, x = _nearest_free2d(blocked, cy, cx)
        return None if y < 0 else (int(y), int(x))
    ys, xs = np.nonzero(~blocked)  # off the map: rare, so a plain scan (row-major = tie order)
    if ys.size == 0:
        return None
    d2 = (ys.astype(np.int64) - cy) ** 2 + (xs.astype(np.int64) - cx) ** 2
    j = int(np.argmin(d2))
    return int(ys[j]), int(xs[j])


def nearest_reachable(blocked: np.ndarray, start: tuple[int, int], cell: tuple[int, int],
                      connectivity: int = 8) -> tuple[int, int] | None:
    """The free cell nearest to ``cell`` (Euclidean, in cells) among those a robot at ``start``
    can reach (its free region; from the nearest free cell if ``start`` is blocked): what to
    suggest for a goal inside an obstacle, rather than a free cell beyond a wall the robot can
    never get to. None if ``start`` has no free region."""
    from scipy import ndimage
    blocked = _check_blocked(blocked)
    connectivity = _check_connectivity(connectivity)
    s = start if _in_map(blocked.shape, start) and not blocked[start] else nearest_free(blocked, start)
    if s is None:
        return None
    labels, _ = ndimage.label(~blocked, structure=np.ones((3, 3)) if connectivity == 8 else None)
    ys, xs = np.nonzero(labels == labels[s])
    cy, cx = _check_cell(cell, "cell")
    d2 = (ys.astype(np.int64) - cy) ** 2 + (xs.astype(np.int64) - cx) ** 2
    j = int(np.argmin(d2))          # row-major order: ties go to the smallest iy, then ix
    return int(ys[j]), int(xs[j])


def _pre_checks(
    blocked: np.ndarray, start: object, goal: object
) -> tuple[tuple[int, int], tuple[int, int], PlanFailure | None]:
    # the typed failures, decided before any propagation (and before the robot moves)
    start = _check_cell(start, "start")
    goal = _check_cell(goal, "goal")
    shape = blocked.shape
    if not _in_map(shape, start):
        return start, goal, PlanFailure(
            FailureKind.START_OFF_MAP, f"start {start} is off the map of shape {shape}"
        )
    if not _in_map(shape, goal):
        return start, goal, PlanFailure(
            FailureKind.GOAL_OFF_MAP, f"goal {goal} is off the map of shape {shape}"
        )
    if blocked[start]:
        nf = nearest_free(blocked, start)
        return start, goal, PlanFailure(
            FailureKind.START_BLOCKED, f"start {start} is inside blocked cells; nearest free {nf}", nf
        )
    if blocked[goal]:
        nf = nearest_free(blocked, goal)
        return start, goal, PlanFailure(
            FailureKind.GOAL_BLOCKED, f"goal {goal} is inside blocked cells; nearest free {nf}", nf
        )
    return start, goal, None


def _make_plan(field2d: np.ndarray, blocked2d: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
               diag: bool) -> Plan | PlanFailure:
    cells, nax, ndg = _descend_checked(field2d, blocked2d, start, diag)
    if cells.shape[0] == 0:
        return PlanFailure(
            FailureKind.NO_PATH, f"goal {goal} is not reachable from start {start}"
        )
    cells = cells.copy()  # drop the growth buffer's slack
    cells.setflags(write=False)
    return Plan(cells=cells, cost=nax + ndg * SQRT2)


def plan(
    blocked: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    connectivity: int = 8,
) -> Plan | PlanFailure:
    """Field from the goal, then descent from the start; typed failures before any work."""
    blocked = _check_blocked(blocked)
    diag = _check_connectivity(connectivity) == 8
    start, goal, failure = _pre_checks(blocked, start, goal)
    if failure is not None:
        return failure
    # The descent consults ``blocked``, so the sentinel labels need no clean-up here.
    dist = _sentinel_field(blocked, goal, diag)
    return _make_plan(_inner(dist, blocked.shape), blocked, start, goal, diag)


# ---------------------------------------------------------------------------------------------
# Incremental planner
# ---------------------------------------------------------------------------------------------


class IncrementalPlanner:
    """A wavefront kept for one goal and repaired in place as cells are blocked or freed.

    After every ``update`` the field is bitwise equal to ``propagate(self.blocked, goal)``.
    """

    def __init__(
        self,
        blocked: np.ndarray,
        goal: tuple[int, int],
        connectivity: int = 8,
        recompute_fraction: float = 0.2,
    ) -> None:
        """``recompute_fraction``: when a repair would invalidate more than this fraction of
        the cells, a full propagation is done instead (it is cheaper by then: a repaired cell
        costs about four times a swept one).  Either way the result is the same."""
        blocked = _check_blocked(blocked)
        if not (isinstance(recompute_fraction, (int, float)) and 0.0 <= recompute_fraction <= 1.0):
            raise ValueError(f"recompute_fraction must be in [0, 1], got {recompute_fraction!r}")
        self._diag = _check_connectivity(connectivity) == 8
        self._connectivity = 8 if self._diag else 4
        self._shape: tuple[int, int] = (int(blocked.shape[0]), int(blocked.shape[1]))
        self._limit = int(recompute_fraction * self._shape[0] * self._shape[1])
        self.recomputes = 0  # full propagations so far (goal changes and fallbacks), for monitoring
        self._bp = _pad(blocked)
        self._wp = self._shape[1] + 2
        self._mark = np.zeros(self._bp.size, np.uint8)
        self._scratch: tuple[np.ndarray, ...] | None = None
        self._blocked_view = self._bp[1:-1, 1:-1].view()
        self._blocked_view.setflags(write=False)
        self._field_cache: np.ndarray | None = None
        self.set_goal(goal)

    # -- properties ---------------------------------------------------------------------------
    @property
    def field(self) -> np.ndarray:
        """The cost field (read-only float64 [iy, ix], inf where blocked or unreachable).

        A snapshot: made on first access after a change (one pass over the grid), then reused
        until the next update.  path() does not need it.
        """
        if self._field_cache is None:
            out = np.empty(self._shape, np.float64)
            _extract(self._dist, self._wp, out)
            out.setflags(write=False)
            self._field_cache = out
        return self._field_cache

    def value(self, cell: tuple[int, int]) -> float:
        """The field at one cell, read in place (no snapshot of the whole field)."""
        iy, ix = int(cell[0]), int(cell[1])
        if not _in_map(self._shape, (iy, ix)):
            raise ValueError(f"cell {cell} is off the map {self._shape}")
        v = float(self._dist[(iy + 1) * self._wp + ix + 1])
        return _INF if v == -_INF else v

    @property
    def blocked(self) -> np.ndarray:
        """Read-only live view of the planner's own copy of the grid."""
        return self._blocked_view

    @property
    def goal(self) -> tuple[int, int]:
        return self._goal

    @property
    def connectivity(self) -> int:
        return self._connectivity

    # -- operations ---------------------------------------------------------------------------
    def set_goal(self, goal: tuple[int, int]) -> None:
        """New goal: full recompute.  An off-map goal is kept and reported by ``path``."""
        self._goal = _check_cell(goal, "goal")
        self._recompute()

    def _goal_flat(self) -> int:
        return (self._goal[0] + 1) * self._wp + self._goal[1] + 1

    def _recompute(self) -> None:
        self.recomputes += 1
        goal = self._goal if _in_map(self._shape, self._goal) else None
        self._dist = _sentinel_field(self._bp[1:-1, 1:-1], goal, self._diag)
        self._field_cache = None

    def _flat_cells(self, cells: object, name: str) -> np.ndarray:
        if cells is None:
            return np.empty(0, np.int64)
        a = np.asarray(cells)
        if a.size == 0:
            return np.empty(0, np.int64)
        if a.ndim != 2 or a.shape[1] != 2 or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"{name} must be an (N, 2) integer array of [iy, ix], got {a.dtype} {a.shape}")
        a = a.astype(np.int64)
        h, w = self._shape
        bad = (a[:, 0] < 0) | (a[:, 0] >= h) | (a[:, 1] < 0) | (a[:, 1] >= w)
        if bad.any():
            raise ValueError(f"{name} has cells off the map of shape {self._shape}: {a[bad][:5].tolist()}")
        return np.unique((a[:, 0] + 1) * self._wp + a[:, 1] + 1)

    def update(self, newly_blocked: np.ndarray | None = None, newly_freed: np.ndarray | None = None) -> None:
        """Apply blocked/freed cells ((N, 2) int [iy, ix]) and repair the field in place.

        Cells already in the requested state are ignored; a cell in both lists is a ValueError.
        """
        nb = self._flat_cells(newly_blocked, "newly_blocked")
        nf = self._flat_cells(newly_freed, "newly_freed")
        if nb.size and nf.size:
            both = np.intersect1d(nb, nf)
            if both.size:
                wp = self._wp
                cells = [(int(i // wp) - 1, int(i % wp) - 1) for i in both[:5]]
                raise ValueError(f"cells both newly blocked and newly freed: {cells}")
        flat = self._bp.reshape(-1)
        nb = nb[~flat[nb]]
        nf = nf[flat[nf]]
        if nb.size == 0 and nf.size == 0:
            return
        flat[nb] = True
        flat[nf] = False
        self._field_cache = None
        g = self._goal_flat()
        if not _in_map(self._shape, self._goal) or flat[g] or np.any(nf == g):
            # no goal on the map, a blocked goal (nothing reaches it), or the goal just freed
            self._recompute()
            return
        if self._scratch is None:
            # np.empty only reserves: pages get touched in proportion to the repaired region
            n = self._bp.size
            self._scratch = (np.empty((3, n), np.int32), np.empty(n, np.int32))
        rings, inv = self._scratch
        if _repair(self._dist, self._mark, self._wp, self._diag, g,
                   nb.astype(np.int32), nf.astype(np.int32), rings, inv, self._limit) < 0:
            self._mark[:] = 0
            self._recompute()

    def path(self, start: tuple[int, int]) -> Plan | PlanFailure:
        """Descent from ``start`` over the current field, with the same typed failures as plan()."""
        start, goal, failure = _pre_checks(self._blocked_view, start, self._goal)
        if failure is not None:
            return failure
        field = _inner(self._dist, self._shape)  # sentinel labels: the descent consults the grid
        return _make_plan(field, self._blocked_view, start, goal, self._diag)


# ---------------------------------------------------------------------------------------------
# Warm-up
# ---------------------------------------------------------------------------------------------


def warm_up() -> None:
    """Compile (or load from the on-disk cache) every kernel for the array layouts the API uses:
    C-contiguous user arrays, padded views, and the planner's read-only views."""
    g = np.zeros((4, 5), np.bool_)
    g[1, 2] = True
    for conn in (4, 8):
        f = propagate(g, (0, 0), conn)
        descend(f, g, (3, 4), conn)
        plan(g, (3, 4), (0, 0), conn)
        plan(g, (1, 2), (0, 0), conn)  # start blocked: nearest_free
        p = IncrementalPlanner(g, (0, 0), conn)
        p.update(np.array([[2, 2]]), np.array([[1, 2]]))
        p.update(np.array([[1, 2]]), None)
        p.path((3, 4))
        descend(p.field, p.blocked, (3, 4), conn)  # the planner's read-only arrays
        descend(np.ascontiguousarray(p.field), g, (3, 4), conn)
    nearest_free(g, (9, 9))
