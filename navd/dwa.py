"""A trajectory-scoring local controller (dynamic window approach), the second local controller.

Theory of operation
-------------------
Each call samples velocity pairs (v, w) in the *dynamic window*: the velocities the base can
reach within one control period ``dt`` from the measured (v_now, w_now) with accelerations
``a_max`` and ``alpha_max``, clipped to [v_min, v_max] x [-w_max, w_max]. The window's corners
are always samples, and so are v = 0 (turning on the spot) and w = 0 (straight) whenever the window
contains them: stopping, turning in place and driving straight must never be missed by the grid.
Near the goal the window's top is lowered to the speed that still stops at the goal with half of
``a_max``, so the robot arrives without overshooting.

Every pair is held constant over ``horizon_s``: the robot's centre runs on a circular arc of
curvature k = w / v (a segment when w = 0) of length L = v * horizon_s. The footprint is a disc of
``radius``, the true body (the planner's c-space adds ``safety`` on top; here it is only a soft
preference). Nothing is integrated: for each obstacle point P, everything is in closed form,

* the signed distance of P from the arc's full circle, written so it stays exact as k -> 0:
  delta = (|k| q - 2 y sgn k) / (1 + sqrt(1 - 2 k y + k^2 q)), q = x^2 + y^2 (for k = 0 it is |y|);
* whether P projects onto the arc [0, L] rather than elsewhere on its circle: sign tests on
  (|k| x, 1 - k y), which is P's direction seen from the circle's centre (no atan2), hence the
  distance from P to the arc: |delta| if it does, else the distance to the nearer end.

The disc touches P somewhere on the arc exactly when that distance is below the radius, so this
is exact for a swept disc (no time steps that a thin post could slip between), and cheap: a point
farther than radius + max(safety, slow_clearance) from the circle is dismissed after one square
root, in a first pass that is branch-free so the compiler vectorises it, and an arc stops at its
first touching point.

A trajectory is **admissible** when no reading lies inside the disc now and the disc, grown by
``contact_margin`` (a few mm: readings sample surfaces, which bulge nearer between two readings),
touches nothing along the longer of the horizon arc and the stopping distance v*dt + v*t_stop/2 of a command held
for one period and then braked along the same arc (t_stop = max(v / a_max, |w| / alpha_max)). A
clear horizon is the stricter test for the paper's robot; braking binds for a fast robot with a
short horizon. A point already inside the margin only must not come nearer, so the margin never
traps the robot. The laser sees only ahead: the map's points (``obstacles``) cover the sides.
A map point inside the body is held to that rule too, not taken for contact: it is a cell's centre,
up to half a cell's diagonal into free space from the surface the cell holds, and where the laser
looks it says whether the surface is there (office seed 101, run 18: a learned box cell 1 cm
inside the body at 87 degrees, the box 1.8 cm clear, held the robot in "contact" for 8 s).

Admissible trajectories are scored (higher is better) on the end point of their horizon arc:

* progress: how much nearer the end point is to a *carrot*, the point ``lookahead`` beyond the
  horizon's reach along the path from the robot's projection on it (the goal when nearer), in units
  of v_max * horizon_s;
* path distance: the end point's distance from the path, in units of the radius;
* heading: the end heading's difference from the path's direction there, in units of pi;
* clearance: the arc's clearance (distance minus radius) saturating at ``safety``, counted against
  the best clearance among the arcs of the same speed: it picks the turn rate that keeps to the
  middle of a gap, but never makes standing still beat entering a gap only a little wider than
  the body (every arc into it loses clearance; at low speed no progress would outweigh that);
* speed: v / v_max.

A speed cap comes from the clearance, so the robot slows where it is tight: v_max at
``slow_clearance`` and above, down to ``narrow_speed`` x v_max at zero clearance. It is a steep
penalty rather than a hard limit, so a robot coming in fast still finds a trajectory and brakes at
a_max instead of finding none.

If no admissible trajectory moves forward, the result has ``ok`` False, v = 0 (a stop, even when
the window could not reach it in one period) and, when turning in place is safe for a disc (no
reading inside the body), a rotation toward the carrot, or toward the open heading nearest it when
the carrot's own is shut (``_open_heading``); else w = 0; the navigator acts on it (its stall
escape, then the progress checks' recoveries).
The same holds when standing still scores best (reason "stalled"): a robot that stands still must
not look as if it were making its way. A path that runs into a wall ends with the robot creeping
up to ``contact_margin`` from it (each step admits a fraction of the clear distance) and then
"blocked". A turn on the spot that scores best (the path lies behind) is ok, unless it turns
toward a heading where a point within the margin shuts the first step while a forward arc is
admissible: that arc is taken instead (else the blocked answer's turn away and this turn back
alternate at a standstill).

When holding (almost) still scores best (v = 0 and a turn rate below half a period's change)
while the carrot lies more than 90 degrees off the heading, the answer is a turn toward the
carrot, as fast as the window allows (ok). Scored, such a case can hold the robot still for
good: on a path that leaves ahead and bends back round a wall end every forward arc loses
progress, and no turn's end heading is nearer the path's direction beside the robot than holding
still (seen: the fast robot, office seed 11).

Laser readings come recentred on the robot (angle 0 ahead, CCW +); readings that are not finite,
<= 0 or >= range_max are no returns and are ignored. Extra obstacle points (learned map cells)
come as (M, 2) in the robot frame; non-finite rows are ignored. Points beyond the horizon's reach
(the longest stopping or horizon arc plus radius + max(safety, slow_clearance)) cannot matter and
are dropped first.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from navd.errors import NavdValueError

__all__ = ["TrajectoryConfig", "TrajectoryConfigError", "TrajectoryInputError", "ControlResult",
           "TrajectoryController", "warm_up"]

_TWO_PI = 2.0 * math.pi
_K_STRAIGHT = 1e-9         # |curvature| (1/m) below which an arc is a segment
# Weight on each m/s above the clearance speed cap: steeper than every other term together, so the
# cap wins whenever the window lets the robot slow down.
_CAP_PENALTY = 8.0


class TrajectoryConfigError(NavdValueError):
    """A TrajectoryConfig value is out of range (``field`` names it)."""

    def __init__(self, field: str, msg: str) -> None:
        super().__init__(f"{field}: {msg}")
        self.field = field


class TrajectoryInputError(NavdValueError):
    """A scan, path, obstacle list or velocity handed to the controller is malformed."""


@dataclass(frozen=True)
class TrajectoryConfig:
    radius: float = 0.275          # m: the true body, a disc (the paper's 0.55 m Pioneer)
    safety: float = 0.07           # m: soft clearance margin; clearance scores saturate here
    v_max: float = 0.3             # m/s (the paper's simulation speed)
    w_max: float = 1.0             # rad/s
    a_max: float = 0.3             # m/s^2: the Pioneer 2DX's braking/acceleration
    alpha_max: float = 1.745       # rad/s^2 (100 deg/s^2, the P2OS default, as navd-sim's body)
    v_min: float = 0.0             # m/s: <= 0; a negative value allows reversing that slowly
    dt: float = 0.1                # s: control period (one scan)
    horizon_s: float = 1.5         # s each (v, w) is held in the rollout
    n_v: int = 11                  # speed samples across the window
    n_w: int = 21                  # turn-rate samples across the window
    lookahead: float = 0.5         # m: carrot this far beyond the horizon's reach along the path
    narrow_speed: float = 0.35     # fraction of v_max allowed at zero clearance
    slow_clearance: float = 0.2    # m: clearance from which full speed is allowed
    range_max: float = 8.0         # m: readings at or beyond are no returns
    w_progress: float = 1.0        # weight of progress toward the carrot
    w_path: float = 0.4            # weight of the end point's distance from the path (per radius)
    w_heading: float = 0.3         # weight of the end heading's error (per pi)
    w_clearance: float = 0.3       # weight of clearance (per safety, saturating; against the best at that speed)
    w_speed: float = 0.2           # weight of speed (per v_max)
    contact_margin: float = 0.005  # m: hard gap kept to points (readings sample surfaces, which bulge between them)

    def __post_init__(self) -> None:
        def num(name: str) -> float:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise TrajectoryConfigError(name, f"must be a finite number, got {v!r}")
            return float(v)

        for name in ("radius", "v_max", "w_max", "a_max", "alpha_max", "dt", "horizon_s", "range_max"):
            if not num(name) > 0:
                raise TrajectoryConfigError(name, f"must be > 0, got {getattr(self, name)!r}")
        for name in ("safety", "lookahead", "slow_clearance", "w_progress", "w_path", "w_heading",
                     "w_clearance", "w_speed"):
            if not num(name) >= 0:
                raise TrajectoryConfigError(name, f"must be >= 0, got {getattr(self, name)!r}")
        if not -self.v_max <= num("v_min") <= 0:
            raise TrajectoryConfigError("v_min", f"must be in [-v_max, 0], got {self.v_min!r}")
        if not 0 <= num("contact_margin") <= 0.1:
            raise TrajectoryConfigError("contact_margin", f"must be in [0, 0.1] m, got {self.contact_margin!r}")
        if not 0 < num("narrow_speed") <= 1:
            raise TrajectoryConfigError("narrow_speed", f"must be a fraction in (0, 1], got {self.narrow_speed!r}")
        reach = self.radius + self.safety + self.v_max * self.v_max / (2.0 * self.a_max)
        if self.range_max < reach:
            # readings beyond range_max are no returns: the controller must see as far as it needs to stop
            raise TrajectoryConfigError("range_max", f"must be at least {reach:.2f} m (radius + safety + the "
                                        f"braking distance from v_max at a_max), got {self.range_max!r}")
        if self.horizon_s < self.dt:
            raise TrajectoryConfigError("horizon_s", f"must be >= dt ({self.dt}), got {self.horizon_s!r}")
        for name, lo, hi in (("n_v", 3, 41), ("n_w", 3, 61)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise TrajectoryConfigError(name, f"must be an integer in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True)
class ControlResult:
    v: float               # m/s
    w: float               # rad/s, CCW positive
    ok: bool               # an admissible trajectory moves forward and the robot is not standing still
    nearest: float         # m from the robot's centre to the nearest point considered (inf if none)
    clearance: float       # m between the body and the nearest point along the chosen arc (points beyond
    #                        the horizon's reach are not considered; inf if none is within it)
    reason: str            # "ok"; else "blocked" (no admissible forward arc), "stalled" (standing still
    #                        scores best, e.g. the path runs into a wall) or "contact" (a reading inside the body)
    n_admissible: int      # admissible (v, w) samples, the turn on the spot included


# ---------------------------------------------------------------------------------------------
# kernels


@njit(cache=True, nogil=True)
def _points(ranges, angles, range_max, obs, reach, out):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Valid scan and obstacle points within reach into out[0:2, :n], the scan's first; returns
    (n, how many of them are the scan's, nearest)."""
    n = 0
    nearest = np.inf
    r2 = reach * reach
    for i in range(ranges.shape[0]):
        r = ranges[i]
        a = angles[i]
        if not (r > 0.0 and r < range_max and np.isfinite(a)):
            continue
        if r < nearest:
            nearest = r
        if r > reach:
            continue
        out[0, n] = r * math.cos(a)
        out[1, n] = r * math.sin(a)
        n += 1
    n_scan = n
    for i in range(obs.shape[0]):
        x = obs[i, 0]
        y = obs[i, 1]
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        d2 = x * x + y * y
        d = math.sqrt(d2)
        if d < nearest:
            nearest = d
        if d2 > r2:
            continue
        out[0, n] = x
        out[1, n] = y
        n += 1
    return n, n_scan, nearest


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _circle_dist(xs, ys, qs, k, sk, out):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    # Branch-free and without division checks so it vectorises: every point's distance from the
    # arc's circle (m2 >= 0 exactly: it is (|k| * distance from the circle's centre)^2).
    ak = abs(k)
    n = min(xs.shape[0], ys.shape[0], qs.shape[0], out.shape[0])
    for i in range(n):
        m2 = 1.0 - 2.0 * k * ys[i] + k * k * qs[i]
        out[i] = abs(ak * qs[i] - 2.0 * sk * ys[i]) / (1.0 + np.sqrt(abs(m2)))


@njit(cache=True, nogil=True, inline="always")
def _on_span(ux, uy, x, phi, length, k):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Whether a point projects inside the arc of turning angle phi (segment: length) from the start.

    (ux, uy) is m (sin t, cos t) for the point's angle t around the circle's centre, m > 0, so the
    test is sign arithmetic on it: no atan2.
    """
    if k == 0.0:
        return 0.0 <= x <= length
    if phi >= _TWO_PI:
        return True
    sp = math.sin(phi)
    cp = math.cos(phi)
    if phi <= math.pi:
        return ux >= 0.0 and uy * sp - ux * cp >= 0.0
    return not (ux < 0.0 and ux * cp - uy * sp > 0.0)


@njit(cache=True, nogil=True, error_model="numpy")
def _arc(xs, ys, qs, rs, n, v, w, length, need, radius, hard, sat, scratch):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """(admissible, clearance) of the forward arc (v > 0, w) for points (xs, ys), q = r^2.

    Admissible: no point within radius + hard of the arc's first ``need`` metres, except that a
    point already that near only must not come nearer. Clearance: distance minus radius along the
    first ``length`` <= need metres, exact below sat (>= hard) and capped at sat; points farther
    than radius + sat from the arc's circle are skipped.
    """
    k = w / v
    if abs(k) < _K_STRAIGHT:
        k = 0.0
    sk = 1.0 if k >= 0.0 else -1.0
    ak = abs(k)
    _circle_dist(xs[:n], ys[:n], qs[:n], k, sk, scratch[:n])
    if k != 0.0:
        ex = math.sin(k * length) / k
        ey = (1.0 - math.cos(k * length)) / k
        nx = math.sin(k * need) / k
        ny = (1.0 - math.cos(k * need)) / k
    else:
        ex = length
        ey = 0.0
        nx = need
        ny = 0.0
    phi_l = ak * length
    phi_n = ak * need
    tail = need > length
    rh = radius + hard
    clear_d = radius + sat  # centre-to-point distance, capped at radius + sat
    for i in range(n):
        d = scratch[i]
        # the circle's distance bounds the arc's from below: a point no nearer than the nearest
        # found so far, nor than radius + hard, changes nothing (on the tail either)
        if d >= clear_d and d >= rh:
            continue
        x = xs[i]
        y = ys[i]
        ux = ak * x
        uy = 1.0 - k * y
        if _on_span(ux, uy, x, phi_l, length, k):
            dist = d
        else:
            dist = min(rs[i], math.hypot(x - ex, y - ey))
        if dist < clear_d:
            clear_d = dist
        # the margin must not trap the robot: a point already inside it must only not come nearer
        lim = min(rh, rs[i] - 1e-7)
        if dist < lim:
            return False, dist - radius
        if tail and d < lim:
            # the stopping tail beyond the horizon must be free too
            if _on_span(ux, uy, x, phi_n, need, k) or math.hypot(x - nx, y - ny) < lim:
                return False, clear_d - radius
    return True, clear_d - radius


@njit(cache=True, nogil=True)
def _path_terms(ex, ey, eth, pts, dirs):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """(distance of (ex, ey) from the polyline pts, heading error at its nearest point in [0, pi])."""
    best = np.inf
    bdir = 0.0
    for j in range(pts.shape[0] - 1):
        ax = pts[j, 0]
        ay = pts[j, 1]
        dx = pts[j + 1, 0] - ax
        dy = pts[j + 1, 1] - ay
        l2 = dx * dx + dy * dy
        t = 0.0
        if l2 > 0.0:
            t = ((ex - ax) * dx + (ey - ay) * dy) / l2
            t = min(1.0, max(0.0, t))
        px = ax + t * dx - ex
        py = ay + t * dy - ey
        d = px * px + py * py
        if d < best:
            best = d
            bdir = dirs[j]
    err = eth - bdir
    err = (err + math.pi) % _TWO_PI - math.pi
    return math.sqrt(best), abs(err)


# Indices into the packed parameter vector (one array instead of twenty arguments: a compiled
# function's dispatch cost grows with its argument count).
_PAR = ("radius", "safety", "v_max", "w_max", "a_max", "alpha_max", "v_min", "dt", "horizon_s", "n_v",
        "n_w", "lookahead", "narrow_speed", "slow_clearance", "range_max", "w_progress", "w_path",
        "w_heading", "w_clearance", "w_speed", "contact_margin")


@njit(cache=True, nogil=True)
def _window(now, acc, dt, lo, hi, cap, n, out):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """n samples of [now - acc dt, now + acc dt] within [lo, hi], the top lowered toward cap as far
    as the window allows, into out; 0 is a sample when inside. Returns the count."""
    a = min(max(now - acc * dt, lo), hi)
    b = max(min(now + acc * dt, hi, max(cap, a)), a)
    if not b > a:
        out[0] = a
        return 1
    best = 0
    for i in range(n):
        out[i] = a + (b - a) * i / (n - 1)
        if abs(out[i]) < abs(out[best]):
            best = i
    out[n - 1] = b
    if a < 0.0 < b:
        out[best] = 0.0
    return n


@njit(cache=True, nogil=True)
def _path_prep(path, v_max, horizon, lookahead, radius, goal_dist):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """The path near the robot: (local polyline from the robot's projection to past the carrot,
    direction of each of its pieces, carrot x, carrot y, remaining length to the goal)."""
    k = path.shape[0]
    cum = np.empty(k)
    cum[0] = 0.0
    for i in range(1, k):
        cum[i] = cum[i - 1] + math.hypot(path[i, 0] - path[i - 1, 0], path[i, 1] - path[i - 1, 1])
    # Project the robot (the origin) on the path's first part only: a path that loops back past
    # the robot later must not pull the projection forward.
    limit = math.hypot(path[0, 0], path[0, 1]) + 3.0
    best = np.inf
    i0 = 0
    t0 = 0.0
    for i in range(k - 1):
        if cum[i] > limit:
            break
        ax = path[i, 0]
        ay = path[i, 1]
        dx = path[i + 1, 0] - ax
        dy = path[i + 1, 1] - ay
        l2 = dx * dx + dy * dy
        t = 0.0
        if l2 > 0.0:
            t = min(1.0, max(0.0, -(ax * dx + ay * dy) / l2))
        px = ax + t * dx
        py = ay + t * dy
        d = px * px + py * py
        if d < best:
            best = d
            i0 = i
            t0 = t
    px = path[i0, 0] + t0 * (path[i0 + 1, 0] - path[i0, 0])
    py = path[i0, 1] + t0 * (path[i0 + 1, 1] - path[i0, 1])
    s0 = cum[i0] + t0 * (cum[i0 + 1] - cum[i0])
    remaining = goal_dist if goal_dist >= 0.0 else cum[k - 1] - s0 + math.sqrt(best)
    s_c = s0 + v_max * horizon + lookahead
    if s_c >= cum[k - 1]:
        cx = path[k - 1, 0]
        cy = path[k - 1, 1]
    else:
        j = i0
        while cum[j + 1] < s_c:
            j += 1
        l = cum[j + 1] - cum[j]
        t = (s_c - cum[j]) / l if l > 0.0 else 0.0
        cx = path[j, 0] + t * (path[j + 1, 0] - path[j, 0])
        cy = path[j, 1] + t * (path[j + 1, 1] - path[j, 1])
    j = i0 + 1
    s_end = s_c + radius
    while j < k - 1 and cum[j] < s_end:
        j += 1
    m = j - i0 + 1
    pts = np.empty((m, 2))
    pts[0, 0] = px
    pts[0, 1] = py
    for i in range(1, m):
        pts[i, 0] = path[i0 + i, 0]
        pts[i, 1] = path[i0 + i, 1]
    dirs = np.empty(m - 1)
    zero = np.empty(m - 1, dtype=np.bool_)
    for i in range(m - 1):
        dx = pts[i + 1, 0] - pts[i, 0]
        dy = pts[i + 1, 1] - pts[i, 1]
        zero[i] = dx == 0.0 and dy == 0.0
        dirs[i] = math.atan2(dy, dx)
    # a zero-length piece (the robot on a vertex, a repeated point) has no direction of its own:
    # it takes the next piece's, or the previous one's at the end
    for i in range(m - 3, -1, -1):
        if zero[i] and not zero[i + 1]:
            dirs[i] = dirs[i + 1]
            zero[i] = False
    for i in range(1, m - 1):
        if zero[i] and not zero[i - 1]:
            dirs[i] = dirs[i - 1]
            zero[i] = False
    return pts, dirs, cx, cy, remaining


_TURN_FIRST = 0.5 * math.pi  # rad: a carrot this far off the heading is turned to when holding still scores best


@njit(cache=True, nogil=True, error_model="numpy")
def _control(ranges, angles, obs, path, v_now, w_now, goal_dist, par, buf, scratch, vs, ws):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """The whole step. Returns (v, w, code, nearest, clearance, n_admissible); code 0 = ok,
    1 = blocked (turning toward the path), 2 = contact, 3 = stalled (standing still scores best)."""
    radius = par[0]
    safety = par[1]
    v_max = par[2]
    w_max = par[3]
    a_max = par[4]
    alpha_max = par[5]
    v_min = par[6]
    dt = par[7]
    horizon = par[8]
    n_v = int(par[9])
    n_w = int(par[10])
    lookahead = par[11]
    narrow = par[12]
    slow_clear = par[13]
    range_max = par[14]
    wp = par[15]
    wpa = par[16]
    wh = par[17]
    wc = par[18]
    wsp = par[19]
    hard = par[20]

    pts, dirs, cx, cy, remaining = _path_prep(path, v_max, horizon, lookahead, radius, goal_dist)
    v_goal = math.sqrt(a_max * max(remaining, 0.0))  # stops at the goal braking with a_max / 2
    nv = _window(v_now, a_max, dt, v_min, v_max, v_goal, n_v, vs)
    nw = _window(w_now, alpha_max, dt, -w_max, w_max, np.inf, n_w, ws)

    u_hi = max(abs(vs[0]), abs(vs[nv - 1]))
    t_stop = max(u_hi / a_max, w_max / alpha_max)
    # clearance matters up to the largest of the score's saturation, the speed cap's ramp and the margin
    sat = max(safety, slow_clear, hard)
    reach = max(u_hi * horizon, u_hi * dt + 0.5 * u_hi * t_stop) + radius + sat
    n, n_scan, nearest = _points(ranges, angles, range_max, obs, reach, buf)
    # Nearest points first: a touching arc is rejected sooner, and the clearance found early lets
    # later points be skipped on their circle distance alone.
    q0 = buf[0, :n] * buf[0, :n] + buf[1, :n] * buf[1, :n]
    order = np.argsort(q0)
    xs = buf[2, :n]
    ys = buf[3, :n]
    qs = buf[4, :n]
    mx = buf[5, :n]  # mirrored x, for reversing
    rs = buf[6, :n]
    r2 = radius * radius
    # A reading already inside the body (a hair too near) blocks every motion but one that leaves
    # it: a point behind the centre is left by driving forward (and a disc turning on the spot
    # sweeps nothing), so only points inside and ahead block; those behind are dropped from the
    # forward arcs' test. Reversing is never offered then (v_min < 0 only). A map point inside the
    # body is no contact: the laser, which sees the surface, says whether there is one.
    inside = False
    m = 0
    for j in range(n):
        i = order[j]
        if q0[i] < r2:
            if buf[0, i] < 0.0 and v_min >= 0.0:
                continue
            if i < n_scan:
                inside = True
            # else a map point (a cell's centre, up to half a cell's diagonal into free space from
            # the surface it holds): only no arc may bring it nearer, as for the margin (_arc)
        xs[m] = buf[0, i]
        ys[m] = buf[1, i]
        qs[m] = q0[i]
        rs[m] = math.sqrt(q0[i])
        mx[m] = -xs[m]
        m += 1
    n = m

    d0 = math.hypot(cx, cy)
    bearing = math.atan2(cy, cx)  # the carrot's
    unit = max(v_max * horizon, 1e-9)
    n_adm = 0
    n_fwd = 0
    base = np.full((nv, nw), -np.inf)  # score without the clearance term
    ccs = np.zeros((nv, nw))
    for iv in range(nv):
        v = vs[iv]
        for iw in range(nw):
            w = ws[iw]
            if inside:
                continue
            if v == 0.0:
                # turning on the spot sweeps nothing a disc does not already cover
                c = sat
                for i in range(n):
                    c = min(c, rs[i] - radius)
                ex = 0.0
                ey = 0.0
            else:
                u = abs(v)
                wf = w if v > 0.0 else -w  # reversing = driving forward in the mirrored frame
                px = xs if v > 0.0 else mx
                length = u * horizon
                t_stop = max(u / a_max, abs(w) / alpha_max)
                need = max(length, u * dt + 0.5 * u * t_stop)
                ok, c = _arc(px, ys, qs, rs, n, u, wf, length, need, radius, hard, sat, scratch)
                if not ok:
                    continue
                if abs(w) * horizon > 1e-9:
                    ex = v * math.sin(w * horizon) / w
                    ey = v * (1.0 - math.cos(w * horizon)) / w
                else:
                    ex = v * horizon
                    ey = 0.0
                if v > 0.0:
                    n_fwd += 1
            n_adm += 1
            pd, he = _path_terms(ex, ey, w * horizon, pts, dirs)
            prog = (d0 - math.hypot(cx - ex, cy - ey)) / unit
            cc = min(max(c, 0.0), safety) / safety if safety > 0.0 else 1.0
            cap = v_max * (narrow + (1.0 - narrow) * min(1.0, max(c, 0.0) / slow_clear)) \
                if slow_clear > 0.0 else v_max
            over = max(0.0, abs(v) - cap)
            base[iv, iw] = (wp * prog - wpa * pd / radius - wh * he / math.pi
                            + wsp * v / v_max - _CAP_PENALTY * over / v_max)
            ccs[iv, iw] = cc
    # Clearance ranks the turn rates of one speed against the best clearance at that speed, so it
    # steers toward the middle of a gap but is no reason to stop short of one: every arc into a
    # gap loses clearance against standing still, and at low speed no progress outweighs that.
    best = -np.inf
    bv = 0.0
    bw = 0.0
    best_f = -np.inf  # the best forward arc's
    fv = 0.0
    fw = 0.0
    for iv in range(nv):
        top = -np.inf
        for iw in range(nw):
            if base[iv, iw] > -np.inf and ccs[iv, iw] > top:
                top = ccs[iv, iw]
        if top == -np.inf:
            continue  # nothing admissible at this speed
        for iw in range(nw):
            sc = base[iv, iw] + wc * (ccs[iv, iw] - top)
            if sc > best:
                best = sc
                bv = vs[iv]
                bw = ws[iw]
            if vs[iv] > 0.0 and sc > best_f:
                best_f = sc
                fv = vs[iv]
                fw = ws[iw]
    step = max(a_max * dt * horizon, 2.0 * hard)
    if n_fwd > 0 and bv == 0.0 and bw != 0.0 and best_f > -np.inf \
            and not _step_open(xs, ys, rs, n, step, radius + hard, bw * dt):
        # A turn on the spot scored best, but toward a heading where no step forward is free (a
        # corner within the margin ahead): the turn away the blocked answer makes (_open_heading)
        # and this turn back would alternate at a standstill. Take the best forward arc instead.
        bv = fv
        bw = fw
    if n_fwd > 0 and bv == 0.0 and abs(bw) < 0.5 * alpha_max * dt and d0 > 1e-6 \
            and abs(bearing) > _TURN_FIRST:
        # Holding (almost) still scored best while the way on lies behind the robot's beam: on a
        # path that leaves ahead and bends back round a wall end every forward arc loses progress,
        # and no turn's end heading is nearer the path's direction beside the robot than holding
        # still, so the score would hold it there for good. Turn toward the carrot instead (a disc
        # sweeps nothing doing so), as fast as the window allows.
        bw = min(max(1.5 * bearing, ws[0]), ws[nw - 1])
    if n_fwd == 0 or (bv == 0.0 and bw == 0.0):
        if inside:
            return 0.0, 0.0, 2, nearest, nearest - radius, n_adm
        turn = bearing
        if n_fwd == 0:
            # blocked: turn to the open heading nearest the carrot's (see _open_heading)
            turn = _open_heading(xs, ys, rs, n, step, radius + hard, bearing)
        w = min(max(1.5 * turn, -w_max), w_max)
        w = min(max(w, ws[0]), ws[nw - 1])
        return 0.0, w, 1 if n_fwd == 0 else 3, nearest, nearest - radius, n_adm
    # the chosen arc's exact clearance (the scoring pass stops looking beyond sat)
    if n == 0:
        c = np.inf
    elif bv == 0.0:
        c = np.inf
        for i in range(n):
            c = min(c, rs[i] - radius)
    else:
        u = abs(bv)
        _, c = _arc(xs if bv > 0.0 else mx, ys, qs, rs, n, u, bw if bv > 0.0 else -bw, u * horizon, u * horizon,
                    radius, hard, np.inf, scratch)
    return bv, bw, 0, nearest, c, n_adm


@njit(cache=True, nogil=True)
def _step_open(xs, ys, rs, n, length, rh, d):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Whether a straight step of `length` along heading d (rad, robot frame) keeps every point
    at least rh from the centre, or no nearer than it is (the arcs' rule)."""
    c = math.cos(d)
    s = math.sin(d)
    for i in range(n):
        x = c * xs[i] + s * ys[i]
        y = -s * xs[i] + c * ys[i]
        if x <= 0.0:
            continue                       # the step leaves it behind
        dist = abs(y) if x < length else math.hypot(x - length, y)
        if dist < min(rh, rs[i] - 1e-7):
            return False
    return True


@njit(cache=True, nogil=True)
def _open_heading(xs, ys, rs, n, length, rh, bearing):  # type: ignore[no-untyped-def]  # numba kernel: typed at compile time
    """Blocked, the heading (rad, robot frame) to turn to on the spot: the one nearest `bearing`
    (the carrot's) along which a straight step of `length` keeps every point at least rh from the
    centre, or no nearer than it is (the arcs' rule); `bearing` itself when it is open or none is.

    Turning toward the carrot is what a blocked robot wants when a wall stands between it and the
    way on; but when what blocks it is a corner within the margin ahead-left and the way on lies
    left past it (the robot came in too near the corner), every forward arc starts toward the
    corner, and turning left to the carrot only points the body at it: the robot turns away first
    (office seed 101, run 18). Candidates are the carrot's bearing and every 10 degrees round; of
    two as near, the one on the carrot's side."""
    best = bearing
    best_err = np.inf
    for k in range(-1, 37):
        d = bearing if k < 0 else -math.pi + k * (math.pi / 18.0)
        if _step_open(xs, ys, rs, n, length, rh, d):
            err = abs((bearing - d + math.pi) % _TWO_PI - math.pi)
            if k < 0:
                return bearing
            # a tie (behind: -pi and pi) turns the carrot's way
            if err < best_err - 1e-9 or (err < best_err + 1e-9 and d * bearing > 0.0):
                best_err = err
                best = d
    return best


_REASONS = ("ok", "blocked", "contact", "stalled")


class TrajectoryController:
    """Dynamic-window local controller; see the module doc. One instance per robot; not thread-safe."""

    def __init__(self, cfg: TrajectoryConfig = TrajectoryConfig()) -> None:
        if not isinstance(cfg, TrajectoryConfig):
            raise TypeError(f"cfg must be a TrajectoryConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self._par = np.array([float(getattr(cfg, k)) for k in _PAR])
        self._buf = np.empty((7, 0))
        self._scratch = np.empty(0)
        self._vs = np.empty(cfg.n_v)
        self._ws = np.empty(cfg.n_w)
        self._no_obs = np.empty((0, 2))
        self._origin = np.zeros((1, 2))

    @staticmethod
    def _array(x: object, name: str) -> np.ndarray:
        try:
            return np.ascontiguousarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise TrajectoryInputError(f"{name} must be numbers ({exc})") from None

    @staticmethod
    def _number(x: object, name: str, *, none_ok: bool = False) -> float:
        if x is None and none_ok:
            return -1.0
        if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)) or not math.isfinite(x):
            raise TrajectoryInputError(f"{name} must be a finite number, got {x!r}")
        return float(x)

    def __call__(self, ranges: object, angles: object, path: object, v_now: float, w_now: float, *,
                 obstacles: object = None,
                 goal_dist: float | None = None) -> ControlResult:
        r = self._array(ranges, "ranges")
        a = self._array(angles, "angles")
        if r.ndim != 1 or a.shape != r.shape:
            raise TrajectoryInputError(
                f"ranges and angles must be 1-D arrays of equal length, got shapes {r.shape} and {a.shape}")
        obs = self._no_obs
        if obstacles is not None:
            obs = self._array(obstacles, "obstacles")
            if obs.size == 0:
                obs = self._no_obs
            elif obs.ndim != 2 or obs.shape[1] != 2:
                raise TrajectoryInputError(f"obstacles must be an (M, 2) array, got shape {obs.shape}")
        p = self._array(path, "path")
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 1:
            raise TrajectoryInputError(f"path must be a non-empty (K, 2) array, got shape {p.shape}")
        if not np.isfinite(p).all():
            raise TrajectoryInputError("path holds non-finite coordinates")
        if p.shape[0] == 1:  # the goal alone: the straight line to it
            p = np.concatenate((self._origin, p))
        v0 = self._number(v_now, "v_now")
        w0 = self._number(w_now, "w_now")
        g = self._number(goal_dist, "goal_dist", none_ok=True)
        if goal_dist is not None and g < 0:
            raise TrajectoryInputError(f"goal_dist must be >= 0 or None, got {goal_dist!r}")
        m = r.shape[0] + obs.shape[0]
        if self._buf.shape[1] < m:
            self._buf = np.empty((7, m))
            self._scratch = np.empty(m)
        v, w, code, nearest, clearance, n_adm = _control(r, a, obs, p, v0, w0, g, self._par, self._buf,
                                                         self._scratch, self._vs, self._ws)
        return ControlResult(float(v), float(w), code == 0, float(nearest), float(clearance), _REASONS[code],
                             int(n_adm))


def warm_up() -> None:
    """Compile (or load from cache) the kernels, so the first scan is not slow."""
    ang = np.linspace(-math.pi / 2, math.pi / 2, 9)
    TrajectoryController()(np.full(9, 0.6), ang, np.array([[0.0, 0.0], [2.0, 0.0]]), 0.1, 0.0,
                           obstacles=np.array([[0.5, 0.4]]))
    TrajectoryController(TrajectoryConfig(v_min=-0.1))(np.full(9, 0.6), ang, np.array([[-1.0, 0.0]]), 0.0, 0.0)
