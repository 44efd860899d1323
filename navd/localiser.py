"""Monte Carlo localisation (a particle filter) on a known prior map.

Theory of operation
-------------------
The belief over the robot's map pose is a set of N weighted particles (x, y, theta). Each scan
runs the steps below, each one compiled loop over the particles (numba; the measurement over
particles x beams); random numbers are drawn with numpy outside the loops:

*Motion* (every call). The odometry increment between the previous and the current odometry
pose is split into rot1, trans, rot2 (Probabilistic Robotics, sample_motion_model_odometry) and
applied to every particle with its own Gaussian noise of std::

    rot1:  sqrt(alpha1 rot1^2 + alpha2 trans^2)      rot2: likewise with rot2
    trans: sqrt(alpha3 trans^2 + alpha4 (rot1^2 + rot2^2))

alpha1 [rad^2/rad^2] rotation from rotation, alpha2 [rad^2/m^2] rotation from translation,
alpha3 [m^2/m^2] translation from translation, alpha4 [m^2/rad^2] translation from rotation. A
step moving backwards (the displacement points more than 90 deg from the heading) is modelled as a
negative translation, so reversing does not read as two half-turns; below 1 cm of translation
rot1 is taken as 0, because the direction of a near-zero displacement is noise (turning in place).
Like the book's model this noise depends on how often it is applied (it is per increment, not per
metre); the defaults suit scans every few centimetres.

*Measurement* (only when the odometry has moved more than ``update_min_d`` or turned more than
``update_min_a`` since the last measurement, and always on the first scan after a reset, so a
standing robot does not grow overconfident by re-reading one view). Likelihood field: at
construction the signed distance to the nearest wall face is computed by an exact Euclidean
distance transform on a grid a few times finer than the map (cells of about ``_FIELD_STEP``, so a
scan places the robot to a fraction of a map cell): positive in free space, negative inside walls,
so a beam ending 3 cm behind a face scores like one ending 3 cm short of it and the field has no
one-sided plateau pulling the estimate into the walls. A beam ending at distance d from a face has::

    p = z_hit * N(d; 0, sigma_hit) + z_rand / range_max

``log p`` is tabulated per field cell for each range_max seen; an endpoint off the map scores
the floor ``z_rand / range_max`` (nothing there explains it). Thin walls would still alias (a pose
one wall-thickness too far puts the endpoints near the wall's *back* face), so each beam also
looks at the point ``sigma_hit / 2`` before its end: if that lies d deep inside a wall the beam
went at least ``sigma_hit / 2 + d`` into it, and it scores no better than a beam ending that far
from a face.

``beams`` returns are taken evenly among the usable ones; no-returns (>= range_max, non-finite,
<= 0) carry no information and are skipped. The comb of picked beams slides by a golden-ratio
fraction of its spacing every update, so the few beams that fix the pose along a corridor (a door
jamb, a far end wall) are read within a few updates instead of being missed on every scan.

A scan's log-likelihood is ``power * sum_b log p_b``, a temperature on the product over beams.
Beams are not independent: map errors, unmapped objects, glass and a slightly wrong map near a
wall err many neighbouring beams alike, and with power 1 the 30 product terms make the weights so
peaked that a scan with such correlated errors wipes out the right particles. The default 0.3
counts a 30-beam scan as about 9 independent readings (in the simulator, whose map is perfect,
power 1 tracks about as well; the factor buys robustness on a real floor).
Weights are kept in the log domain for the update, shifted by their maximum, so they cannot
underflow to 0/0: there is never a NaN, whatever the scan.

*Resampling*: when the effective sample size n_eff = 1 / sum w^2 falls below
``resample_neff * N``, low-variance (systematic) resampling draws N particles with one uniform
offset, then the weights are uniform. The reported n_eff is the value before resampling.

*Lost filter*: if even the best particle explains the scan no better than every beam ending
``_LOST_SIGMAS`` sigma_hit from a wall (geometric mean of its beam likelihoods), the filter is
*lost*: the estimate is reported with ``lost=True``; the set is resampled, and a fraction
``_INJECT_FRACTION`` of it is replaced by particles drawn around the estimate, whose spread
starts at ``_RECOVER_STD`` and doubles on every further lost update (up to ``_RECOVER_MAX``), so
a small slip is found again fast and a large one eventually.

*Unmapped objects in view*: a scan whose beams mostly end short of where the map puts the first
wall along them (at the current estimate: a box, a person, a U of crates the prior map does not
show), while hardly any goes through a mapped wall, says nothing the map can check: a wrong pose
would send beams through walls too. Such a scan is *occluded*: the measurement step is skipped
(odometry alone carries the particles; ``occluded`` counts these), it is never *lost*, and no
recovery particles are spread. Without it, standing in a U of unmapped crates in a long featureless
hall read as lost, and the recovery spread (metres along a hall that looks the same everywhere) let
the estimate run 20 m down the hall. The expected range is found by sphere tracing the signed
field from the laser (steps of the distance to the nearest face), so it costs a few steps per
beam for one pose. Shares: ``_OCCLUDED_SHORT`` of the beams short by more than ``_LOST_SIGMAS``
sigma_hit, at most ``_OCCLUDED_LONG`` long by as much.

*Output*: the weighted mean (theta as a circular mean), the weighted covariance (theta
differences wrapped about the mean), n_eff, and the correction ``map <- odom`` transform
``C = estimate o odom^-1``, so ``C o odom_pose`` corrects every odometry message between scans.
Before the first scan (or with no reset) the filter starts at the first odometry pose: the
odometry frame coincides with the map frame at start, as on the robot and in the simulator.

All randomness comes from one numpy Generator seeded by ``seed``: a run is a pure function of the
seed and the sequence of calls. Time (``stamp``) is an argument only, recorded for the caller.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any, cast
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.ndimage import distance_transform_edt
from navd import validate as V
from navd.errors import NavdValueError
from navd.robot import PIONEER, RobotGeometry

__all__ = [
    "LocaliserError",
    "LocaliserConfig",
    "Estimate",
    "Localiser",
    "compose",
    "inverse",
    "warm_up",
]

_MIN_TRANS = 0.01  # m: below this the heading of a displacement is noise, rot1 := 0
_LOST_SIGMAS = 3.0  # best particle's beams no better than this many sigma_hit off a wall -> lost
_INJECT_FRACTION = 0.5  # share of the set replaced by recovery particles when lost
_RECOVER_STD = (0.5, 0.5)  # first recovery spread (m, rad); doubles per consecutive lost update
_RECOVER_MAX = (4.0, math.pi)
_OCCLUDED_SHORT = 0.5  # share of beams ending short of the mapped first wall (at the estimate) ...
_OCCLUDED_LONG = 0.1  # ... with at most this share going through one: an occluded scan (not lost)
_FIELD_STEP = 0.0125  # m: target cell size of the likelihood field
_FIELD_BUDGET = 2_000_000  # field cells at most; 16 bytes each (field + 2 tables per range_max)


class LocaliserError(NavdValueError):
    """Bad configuration or input to the localiser."""


_finite = functools.partial(V.finite, error=LocaliserError)


def _int(name: str, v: object, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise LocaliserError(f"{name} must be an integer >= {lo}, got {v!r}")
    return int(v)


def _pose(name: str, p: object) -> tuple[float, float, float]:
    try:
        x, y, th = cast("Sequence[Any]", p)   # anything unpackable; checked below
    except (TypeError, ValueError):
        raise LocaliserError(f"{name} must be a pose (x, y, theta), got {p!r}") from None
    return (_finite(f"{name} x", x), _finite(f"{name} y", y), _finite(f"{name} theta", th))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------- SE(2)


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a o b: the pose b (given in frame a) expressed in a's parent frame; theta wrapped to [-pi, pi)."""
    ax, ay, at = a
    bx, by, bt = b
    c, s = math.cos(at), math.sin(at)
    return (ax + c * bx - s * by, ay + s * bx + c * by, _wrap(at + bt))


def inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    """a^-1, so that compose(a, inverse(a)) is the identity."""
    ax, ay, at = a
    c, s = math.cos(at), math.sin(at)
    return (-c * ax - s * ay, s * ax - c * ay, _wrap(-at))


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class LocaliserConfig:
    """Particle filter parameters (SI units). ``enabled`` is for the daemon: off by default."""

    enabled: bool = False
    particles: int = 300
    beams: int = 30
    sigma_hit: float = 0.1  # m: std of a hit about the nearest wall
    z_hit: float = 0.9
    z_rand: float = 0.1  # weight of the uniform "anything" term; > 0 so no beam can veto a particle
    alpha1: float = 0.1  # rotation noise from rotation
    alpha2: float = 0.1  # rotation noise from translation (rad^2 / m^2)
    alpha3: float = 0.1  # translation noise from translation
    alpha4: float = 0.02  # translation noise from rotation (m^2 / rad^2)
    update_min_d: float = 0.05  # m of odometry travel between measurement updates
    update_min_a: float = 0.05  # rad of odometry turn between measurement updates
    resample_neff: float = 0.5  # resample when n_eff < resample_neff * particles
    init_std_xy: float = 0.1  # m: spread of a reset
    init_std_theta: float = 0.05  # rad
    power: float = 0.3  # exponent on a scan's likelihood (see the module notes); 1 = independent beams
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise LocaliserError(f"enabled must be true or false, got {self.enabled!r}")
        _int("particles", self.particles, 1)
        _int("beams", self.beams, 1)
        _int("seed", self.seed, 0)
        for k in ("sigma_hit", "z_hit", "z_rand", "power"):
            if _finite(k, getattr(self, k)) <= 0.0:
                raise LocaliserError(f"{k} must be > 0, got {getattr(self, k)!r}")
        for k in ("alpha1", "alpha2", "alpha3", "alpha4", "update_min_d", "update_min_a",
                  "init_std_xy", "init_std_theta"):
            if _finite(k, getattr(self, k)) < 0.0:
                raise LocaliserError(f"{k} must be >= 0, got {getattr(self, k)!r}")
        r = _finite("resample_neff", self.resample_neff)
        if not 0.0 <= r <= 1.0:
            raise LocaliserError(f"resample_neff must be a fraction in [0, 1], got {self.resample_neff!r}")


@dataclass(frozen=True)
class Estimate:
    """The filter's answer after one scan (map frame)."""

    x: float
    y: float
    theta: float
    cov: np.ndarray = field(compare=False)  # 3x3 over (x, y, theta), read-only
    n_eff: float
    updated: bool  # the measurement step ran on this scan
    lost: bool  # no particle explained the scan; recovery particles were injected
    correction: tuple[float, float, float]  # map <- odom: corrected = correction o odom_pose

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)


# --------------------------------------------------------------------------- compiled kernels


@njit(cache=True)
def _scan_loglik(p, beams, table, through, res, ox, oy, outside):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled (a numba kernel: typed by numba)
    """Sum over beams of log p for every particle (N, 3).

    ``beams`` rows are (ex, ey, qx, qy) in the robot frame: the endpoint and a point a little
    before it (NaN: none). ``table`` is log p per field cell, bottom-left corner at (ox, oy); an
    endpoint off it scores ``outside``. ``through`` caps the score of a beam by its back point:
    the log p of the least penetration that puts the back point there (+inf in free cells)."""
    n = p.shape[0]
    nb = beams.shape[0]
    h, w = table.shape
    fw = float(w)
    fh = float(h)
    out = np.empty(n)
    inv = 1.0 / res
    for i in range(n):
        # in field cells: rotation pre-scaled by 1 / res
        c = math.cos(p[i, 2]) * inv
        s = math.sin(p[i, 2]) * inv
        px = (p[i, 0] - ox) * inv
        py = (p[i, 1] - oy) * inv
        acc = 0.0
        for j in range(nb):
            ex = beams[j, 0]
            ey = beams[j, 1]
            fx = px + c * ex - s * ey
            fy = py + s * ex + c * ey
            # compare as floats first: a far-off particle must not overflow the int conversion
            if fx >= 0.0 and fy >= 0.0 and fx < fw and fy < fh:
                v = table[int(fy), int(fx)]
                qx = beams[j, 2]
                qy = beams[j, 3]
                gx = px + c * qx - s * qy
                gy = py + s * qx + c * qy
                if gx >= 0.0 and gy >= 0.0 and gx < fw and gy < fh:  # NaN (no back point) fails
                    t = through[int(gy), int(gx)]
                    if t < v:
                        v = t
                acc += v
            else:
                acc += outside
        out[i] = acc
    return out


@njit(cache=True)
def _beam_fit(pose, beams, off, field, res, ox, oy, tol):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled (a numba kernel: typed by numba)
    """(short, long) counts of beams, for one pose: a beam ending more than ``tol`` before the first
    mapped wall along it (the expected range: sphere tracing the signed field from the laser) is
    short, one ending more than ``tol`` beyond it is long. Off the field the trace ends: the
    expected range is then where it left (beams there are neither, unless they end short of it)."""
    h, w = field.shape
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    lx = pose[0] + c * off
    ly = pose[1] + s * off
    n_short = 0
    n_long = 0
    for j in range(beams.shape[0]):
        bx = beams[j, 0] - off
        by = beams[j, 1]
        r = math.sqrt(bx * bx + by * by)
        if r <= 0.0:
            continue
        dx = (c * bx - s * by) / r
        dy = (s * bx + c * by) / r
        t = 0.0
        hit = False
        limit = r + tol + res
        while t < limit:
            fx = (lx + t * dx - ox) / res
            fy = (ly + t * dy - oy) / res
            if not (fx >= 0.0 and fy >= 0.0 and fx < w and fy < h):
                break
            d = field[int(fy), int(fx)]
            if d <= 0.0:
                hit = True
                break
            t += max(d, res)
        if hit:
            if r < t - tol:
                n_short += 1
            elif r > t + tol:
                n_long += 1
        elif t >= limit and r < limit:
            # no wall along the whole beam (and beyond its end by tol): it ends in free space,
            # short of anything the map shows
            n_short += 1
    return n_short, n_long


@njit(cache=True)
def _select_beams(r, a, range_max, k, u, off, back):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled (a numba kernel: typed by numba)
    """Rows (ex, ey, qx, qy) in the robot frame for k returns spread evenly over the usable ones
    (finite, 0 < r < range_max), the comb offset by u in [0, 1) of its spacing: endpoint and the
    back point ``back`` before it (NaN when the beam is shorter than that)."""
    n = r.shape[0]
    use = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        ri = r[i]
        if ri > 0.0 and ri < range_max:  # false for NaN; inf fails the second test
            use[m] = i
            m += 1
    k = min(k, m)
    out = np.empty((k, 4))
    step = m / k if k > 0 else 0.0
    for j in range(k):
        # spacing m / k >= 1, so the picks are distinct
        i = use[min(int((j + u) * step), m - 1)]
        c = math.cos(a[i])
        s = math.sin(a[i])
        out[j, 0] = off + r[i] * c
        out[j, 1] = r[i] * s
        q = r[i] - back
        if q > 0.0:
            out[j, 2] = off + q * c
            out[j, 3] = q * s
        else:
            out[j, 2] = np.nan
            out[j, 3] = np.nan
    return out


@njit(cache=True)
def _motion(p, e, rot1, trans, rot2, s_rot1, s_trans, s_rot2):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled (a numba kernel: typed by numba)
    """Apply (rot1, trans, rot2) with per-particle noise e (3, N) to every particle, in place."""
    for i in range(p.shape[0]):
        h = p[i, 2] + rot1 + s_rot1 * e[0, i]
        t = trans + s_trans * e[1, i]
        p[i, 0] += t * math.cos(h)
        p[i, 1] += t * math.sin(h)
        th = h + rot2 + s_rot2 * e[2, i]
        p[i, 2] = (th + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def _weighted_stats(p, w):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled (a numba kernel: typed by numba)
    """Weighted mean (circular for theta) and covariance (theta wrapped about its mean)."""
    n = p.shape[0]
    x = 0.0
    y = 0.0
    sn = 0.0
    cs = 0.0
    for i in range(n):
        x += w[i] * p[i, 0]
        y += w[i] * p[i, 1]
        sn += w[i] * math.sin(p[i, 2])
        cs += w[i] * math.cos(p[i, 2])
    th = math.atan2(sn, cs)
    cov = np.zeros((3, 3))
    for i in range(n):
        d0 = p[i, 0] - x
        d1 = p[i, 1] - y
        d2 = (p[i, 2] - th + math.pi) % (2.0 * math.pi) - math.pi
        wi = w[i]
        cov[0, 0] += wi * d0 * d0
        cov[0, 1] += wi * d0 * d1
        cov[0, 2] += wi * d0 * d2
        cov[1, 1] += wi * d1 * d1
        cov[1, 2] += wi * d1 * d2
        cov[2, 2] += wi * d2 * d2
    cov[1, 0] = cov[0, 1]
    cov[2, 0] = cov[0, 2]
    cov[2, 1] = cov[1, 2]
    return x, y, th, cov


@njit(cache=True)
def _systematic(w, u):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled (a numba kernel: typed by numba)
    """Low-variance resampling: indices of the particles hit by the comb (u + k) / N."""
    n = w.shape[0]
    idx = np.empty(n, dtype=np.int64)
    c = w[0]
    j = 0
    for k in range(n):
        target = (u + k) / n
        while c < target and j < n - 1:  # j < n - 1: the sum may end a hair below 1
            j += 1
            c += w[j]
        idx[k] = j
    return idx


def warm_up() -> None:
    """Compile (or load from cache) the kernels, so the first scan of a run is not slow."""
    beams = np.array([[1.0, 0.0, 0.5, 0.0], [1.0, 0.0, np.nan, np.nan]])
    p = np.zeros((2, 3))
    _scan_loglik(p, beams, np.zeros((2, 2), np.float32), np.zeros((2, 2), np.float32), 1.0, 0.0, 0.0, -1.0)
    _motion(p, np.zeros((3, 2)), 0.1, 0.1, 0.1, 0.1, 0.1, 0.1)
    _select_beams(np.array([1.0, 9.0, np.nan]), np.zeros(3), 8.0, 2, 0.5, 0.0, 0.05)
    _beam_fit(np.zeros(3), beams, 0.0, np.ones((2, 2)), 1.0, 0.0, 0.0, 0.3)
    _weighted_stats(p, np.full(2, 0.5))
    _systematic(np.full(2, 0.5), 0.5)


# --------------------------------------------------------------------------- the filter


def _signed_field(occ: np.ndarray, f: int, fres: float) -> np.ndarray:
    """Signed distance to the nearest wall face at the centres of a grid f times finer than occ.

    Each fine cell is a whole part of a map cell, so the faces are exact; the centre-to-centre
    Euclidean transform less half a fine cell is then the distance to a face (exact along the
    axes, within (sqrt 2 - 1) / 2 fine cells near corners). Inside walls the sign is negative:
    a beam ending behind a face is as wrong as one ending short of it, so the field has no
    one-sided plateau that pulls the estimate into the walls."""
    fine = np.repeat(np.repeat(occ, f, axis=0), f, axis=1)
    out = np.full(fine.shape, np.inf)
    if fine.any() and not fine.all():  # scipy's EDT is meaningless without a background
        d_free = distance_transform_edt(~fine) * fres - 0.5 * fres
        d_wall = distance_transform_edt(fine) * fres - 0.5 * fres
        out = np.where(fine, -d_wall, d_free)
    return out


def _ro(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


class Localiser:
    """MCL on a fixed wall grid (``walls[iy, ix]`` true/nonzero = wall, iy = 0 the bottom row)."""

    def __init__(self, walls: np.ndarray, resolution: float, origin: tuple[float, float],
                 cfg: LocaliserConfig = LocaliserConfig(), *, geometry: RobotGeometry = PIONEER) -> None:
        if not isinstance(cfg, LocaliserConfig):
            raise LocaliserError(f"cfg must be a LocaliserConfig, got {cfg!r}")
        if not isinstance(geometry, RobotGeometry):
            raise LocaliserError(f"geometry must be a RobotGeometry, got {geometry!r}")
        # m: the laser ahead of the robot's centre (the filter tracks the centre's pose)
        self.laser_offset = geometry.laser_offset
        occ = np.asarray(walls)
        if occ.ndim != 2 or occ.shape[0] < 1 or occ.shape[1] < 1:
            raise LocaliserError(f"walls must be a non-empty 2-D array [iy, ix], got shape {occ.shape}")
        if occ.dtype != np.bool_:
            if not np.issubdtype(occ.dtype, np.integer):
                raise LocaliserError(f"walls must be a bool (or integer) array, got dtype {occ.dtype}")
            if occ.min() < 0:
                # an int8 Grid.data has -1 for unknown: ambiguous, ask for the explicit wall mask
                raise LocaliserError("walls has negative (unknown) cells; pass a bool array such as grid.occupied()")
            occ = occ != 0
        res = _finite("resolution", resolution)
        if res <= 0.0:
            raise LocaliserError(f"resolution must be > 0, got {resolution!r}")
        try:
            ox, oy = origin
        except (TypeError, ValueError):
            raise LocaliserError(f"origin must be a pair (x, y), got {origin!r}") from None
        self.cfg = cfg
        self.resolution = res
        self.origin = (_finite("origin x", ox), _finite("origin y", oy))
        # The field is sampled f times finer than the map (cells ~_FIELD_STEP), so a scan can place
        # the robot to a fraction of a map cell; f shrinks on big maps to bound the memory.
        h, w = occ.shape
        f = max(1, int(math.ceil(res / _FIELD_STEP - 1e-9)))
        while f > 1 and h * w * f * f > _FIELD_BUDGET:
            f -= 1
        self._fres = res / f
        self._field = _ro(_signed_field(occ, f, self._fres))
        # A beam whose point ``_back`` before its end lies d deep in a wall went at least
        # _back + d into that wall, and scores no better than a beam ending that far from one.
        # Without it thin walls alias: a pose one wall-thickness too far puts the endpoints near
        # the wall's back face. _back is small against sigma_hit (a true return scatters less).
        self._back = 0.5 * cfg.sigma_hit
        self._tables: dict[float, tuple[np.ndarray, np.ndarray, float, float]] = {}

        n = cfg.particles
        self._rng = np.random.default_rng(cfg.seed)
        self._p = np.zeros((n, 3))
        self._w = np.full(n, 1.0 / n)
        self._initialised = False
        self._prev_odom: tuple[float, float, float] | None = None
        self._last_update_odom: tuple[float, float, float] | None = None
        self._force_update = True
        self._lost_streak = 0
        self._correction = (0.0, 0.0, 0.0)
        self._estimate: Estimate | None = None
        self.last_stamp: float | None = None
        self.updates = 0  # measurement steps run
        self.resamples = 0
        self.lost_count = 0
        self.occluded = 0  # measurement steps skipped: the scan was mostly of unmapped objects

    # ------------------------------------------------------------------ views

    @property
    def particles(self) -> np.ndarray:
        """(N, 3) x, y, theta in the map frame (read-only view)."""
        return _ro(self._p)

    @property
    def weights(self) -> np.ndarray:
        """(N,) normalised weights (read-only view)."""
        return _ro(self._w)

    @property
    def field(self) -> np.ndarray:
        """Signed distance (m) to the nearest wall face, sampled every :attr:`field_resolution`
        over the map ([iy, ix], iy = 0 the bottom): > 0 in free space, < 0 inside walls, inf when
        the map has no walls (or no free cells)."""
        return self._field

    @property
    def field_resolution(self) -> float:
        return self._fres

    @property
    def estimate(self) -> Estimate | None:
        """The last :meth:`update` result (None before the first)."""
        return self._estimate

    @property
    def correction(self) -> tuple[float, float, float]:
        """map <- odom after the last update (identity before the first)."""
        return self._correction

    def distance(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """|field| at points: how far (m) each point is from the nearest wall face, to within a
        field cell; inf off the map (an endpoint there is unexplained)."""
        fx = (np.asarray(xs, dtype=np.float64) - self.origin[0]) / self._fres
        fy = (np.asarray(ys, dtype=np.float64) - self.origin[1]) / self._fres
        fx, fy = np.broadcast_arrays(fx, fy)
        h, w = self._field.shape
        inside = (fx >= 0) & (fy >= 0) & (fx < w) & (fy < h)
        out = np.full(fx.shape, np.inf)
        out[inside] = np.abs(self._field[fy[inside].astype(np.int64), fx[inside].astype(np.int64)])
        return out

    def beam_likelihood(self, d: np.ndarray, range_max: float) -> np.ndarray:
        """p = z_hit N(d; 0, sigma_hit) + z_rand / range_max, for distances d to the nearest wall."""
        c = self.cfg
        d = np.asarray(d, dtype=np.float64)
        with np.errstate(over="ignore", under="ignore", invalid="ignore"):
            g = np.exp(-0.5 * (d / c.sigma_hit) ** 2) / (c.sigma_hit * math.sqrt(2.0 * math.pi))
        g = np.where(np.isfinite(d), g, 0.0)
        return c.z_hit * g + c.z_rand / range_max

    def _table(self, range_max: float) -> tuple[np.ndarray, np.ndarray, float, float]:
        """(log p per field cell, the penetration cap per cell, log p off the map, log p of the
        'lost' level) for one range_max."""
        t = self._tables.get(range_max)
        if t is None:
            if len(self._tables) > 8:  # a driver that changes range_max every scan must not leak
                self._tables.clear()
            table = np.ascontiguousarray(np.log(self.beam_likelihood(np.abs(self._field), range_max)),
                                         dtype=np.float32)
            inside = self._field < 0.0
            through = np.full(self._field.shape, np.inf)
            through[inside] = np.log(self.beam_likelihood(self._back - self._field[inside], range_max))
            through = np.ascontiguousarray(through, dtype=np.float32)
            outside = math.log(self.cfg.z_rand / range_max)
            lost = float(np.log(self.beam_likelihood(np.array(_LOST_SIGMAS * self.cfg.sigma_hit), range_max)))
            t = (table, through, outside, lost)
            self._tables[range_max] = t
        return t

    def scan_loglik(self, poses: np.ndarray, ranges: np.ndarray, angles: np.ndarray,
                    range_max: float) -> np.ndarray:
        """Unpowered sum of log p over the given beams (all usable ones, no subsampling) for each
        pose in (M, 3); for inspection and tests."""
        r, a = self._check_scan(ranges, angles, range_max)
        beams = _select_beams(r, a, float(range_max), r.size, 0.0, self.laser_offset, self._back)
        table, through, outside, _ = self._table(float(range_max))
        p = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, 3))
        out: np.ndarray = _scan_loglik(p, beams, table, through, self._fres,
                                       self.origin[0], self.origin[1], outside)
        return out

    # ------------------------------------------------------------------ control

    def reset(self, pose: tuple[float, float, float], std_xy: float | None = None,
              std_theta: float | None = None) -> None:
        """Spread the particles about ``pose`` (map frame): Gaussian, std_xy in x and y, std_theta.

        The next :meth:`update` applies no motion (its odometry pose is paired with ``pose``) and
        always runs the measurement step."""
        x, y, th = _pose("pose", pose)
        sxy = self.cfg.init_std_xy if std_xy is None else _finite("std_xy", std_xy)
        sth = self.cfg.init_std_theta if std_theta is None else _finite("std_theta", std_theta)
        if sxy < 0.0 or sth < 0.0:
            raise LocaliserError(f"std_xy and std_theta must be >= 0, got {sxy!r}, {sth!r}")
        n = self.cfg.particles
        e = self._rng.standard_normal((n, 3))
        self._p[:, 0] = x + sxy * e[:, 0]
        self._p[:, 1] = y + sxy * e[:, 1]
        self._p[:, 2] = th + sth * e[:, 2]
        self._p[:, 2] = (self._p[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
        self._w.fill(1.0 / n)
        self._initialised = True
        self._prev_odom = None
        self._last_update_odom = None
        self._force_update = True
        self._lost_streak = 0

    def correct(self, odom_pose: tuple[float, float, float]) -> tuple[float, float, float]:
        """The map pose for an odometry pose: correction o odom_pose."""
        return compose(self._correction, _pose("odom_pose", odom_pose))

    def update(self, odom_pose: tuple[float, float, float], ranges: np.ndarray, angles: np.ndarray,
               range_max: float, stamp: float) -> Estimate:
        """One scan: motion from the last odometry pose, measurement if moved enough, resample if
        degenerate. ``ranges`` and ``angles`` (rad, robot frame) are matching 1-D arrays."""
        odom = _pose("odom_pose", odom_pose)
        r, a = self._check_scan(ranges, angles, range_max)
        rmax = float(range_max)
        self.last_stamp = _finite("stamp", stamp)
        if not self._initialised:
            self.reset(odom)

        if self._prev_odom is not None:
            self._move(self._prev_odom, odom)
        self._prev_odom = odom

        due = self._force_update
        if not due and self._last_update_odom is not None:
            rel = compose(inverse(self._last_update_odom), odom)
            due = math.hypot(rel[0], rel[1]) > self.cfg.update_min_d or abs(rel[2]) > self.cfg.update_min_a

        updated = lost = False
        n = self.cfg.particles
        n_eff = 1.0 / float(np.dot(self._w, self._w))
        if due:
            # the comb slides by a golden-ratio fraction of its spacing every update (see above)
            u = (self.updates * 0.6180339887498949) % 1.0
            beams = _select_beams(r, a, rmax, self.cfg.beams, u, self.laser_offset, self._back)
            k = beams.shape[0]
            if k and self._occluded(beams):
                # mostly unmapped objects in view: nothing to weigh (see the module notes); try
                # again once the robot has moved on
                k = 0
                self.occluded += 1
                self._force_update = False
                self._last_update_odom = odom
            if k:
                table, through, outside, lost_level = self._table(rmax)
                ll = _scan_loglik(self._p, beams, table, through, self._fres,
                                  self.origin[0], self.origin[1], outside)
                # a weight that underflowed to 0 stays (as good as) 0, without a log(0) warning
                logw = np.log(np.maximum(self._w, 1e-300)) + self.cfg.power * ll
                logw -= logw.max()
                w = np.exp(logw)
                self._w = w / w.sum()
                n_eff = 1.0 / float(np.dot(self._w, self._w))
                lost = float(ll.max()) / k < lost_level
                updated = True
                self.updates += 1
                self._force_update = False
                self._last_update_odom = odom

        x, y, th, cov = self._mean()
        self._correction = compose((x, y, th), inverse(odom))
        est = Estimate(x, y, th, _ro(cov), n_eff, updated, lost, self._correction)

        if updated:
            if lost:
                self.lost_count += 1
                self._lost_streak += 1
                self._resample()
                self._inject((x, y, th))
            else:
                self._lost_streak = 0
                if n_eff < self.cfg.resample_neff * n:
                    self._resample()
        self._estimate = est
        return est

    # ------------------------------------------------------------------ steps

    def _occluded(self, beams: np.ndarray) -> bool:
        x, y, th, _ = self._mean()
        tol = _LOST_SIGMAS * self.cfg.sigma_hit
        n_short, n_long = _beam_fit(np.array([x, y, th]), beams, self.laser_offset, self._field, self._fres,
                                    self.origin[0], self.origin[1], tol)
        k = beams.shape[0]
        return bool(n_short >= _OCCLUDED_SHORT * k and n_long <= _OCCLUDED_LONG * k)

    def _check_scan(self, ranges: np.ndarray, angles: np.ndarray, range_max: float) -> tuple[np.ndarray, np.ndarray]:
        rm = _finite("range_max", range_max)
        if rm <= 0.0:
            raise LocaliserError(f"range_max must be > 0, got {range_max!r}")
        try:
            r = np.asarray(ranges, dtype=np.float64)
            a = np.asarray(angles, dtype=np.float64)
        except (TypeError, ValueError):
            raise LocaliserError("ranges and angles must be numeric arrays") from None
        if r.ndim != 1 or a.ndim != 1 or r.shape != a.shape or r.size == 0:
            raise LocaliserError(f"ranges and angles must be 1-D arrays of the same non-zero length, "
                                 f"got shapes {r.shape} and {a.shape}")
        if not np.isfinite(a).all():
            raise LocaliserError("angles must be finite")
        return r, a

    def _move(self, p0: tuple[float, float, float], p1: tuple[float, float, float]) -> None:
        dx, dy = p1[0] - p0[0], p1[1] - p0[1]
        trans = math.hypot(dx, dy)
        dth = _wrap(p1[2] - p0[2])
        if trans < _MIN_TRANS:
            rot1 = 0.0
            # keep the sign of a small move along the heading (a creep backwards stays backwards)
            if dx * math.cos(p0[2]) + dy * math.sin(p0[2]) < 0.0:
                trans = -trans
        else:
            rot1 = _wrap(math.atan2(dy, dx) - p0[2])
            if abs(rot1) > 0.5 * math.pi:  # driving backwards
                rot1 = _wrap(rot1 - math.pi)
                trans = -trans
        rot2 = _wrap(dth - rot1)
        if trans == 0.0 and dth == 0.0:
            return  # standing still: no motion, no noise
        c = self.cfg
        s_rot1 = math.sqrt(c.alpha1 * rot1 * rot1 + c.alpha2 * trans * trans)
        s_trans = math.sqrt(c.alpha3 * trans * trans + c.alpha4 * (rot1 * rot1 + rot2 * rot2))
        s_rot2 = math.sqrt(c.alpha1 * rot2 * rot2 + c.alpha2 * trans * trans)
        e = self._rng.standard_normal((3, self._p.shape[0]))
        _motion(self._p, e, rot1, trans, rot2, s_rot1, s_trans, s_rot2)

    def _mean(self) -> tuple[float, float, float, np.ndarray]:
        x, y, th, cov = _weighted_stats(self._p, self._w)
        return float(x), float(y), float(th), cov

    def _resample(self) -> None:
        idx = _systematic(self._w, self._rng.random())
        self._p = self._p[idx]
        self._w = np.full(self._p.shape[0], 1.0 / self._p.shape[0])
        self.resamples += 1

    def _inject(self, around: tuple[float, float, float]) -> None:
        n = self._p.shape[0]
        m = max(1, int(round(_INJECT_FRACTION * n)))
        grow = 2.0 ** (self._lost_streak - 1)
        sxy = min(_RECOVER_STD[0] * grow, _RECOVER_MAX[0])
        sth = min(_RECOVER_STD[1] * grow, _RECOVER_MAX[1])
        idx = self._rng.choice(n, size=m, replace=False)
        e = self._rng.standard_normal((m, 3))
        self._p[idx, 0] = around[0] + sxy * e[:, 0]
        self._p[idx, 1] = around[1] + sxy * e[:, 1]
        self._p[idx, 2] = (around[2] + sth * e[:, 2] + math.pi) % (2.0 * math.pi) - math.pi
        self._w.fill(1.0 / n)
