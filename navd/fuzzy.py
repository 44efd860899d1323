"""Possibility-theory (fuzzy) obstacle avoider after Al-Jumaily & Leung (2005).

Theory of operation
-------------------
Every laser reading closer than the avoidance window ``W = window_factor * R`` (2R by default)
is an obstacle *possibility*. Each one is fuzzified on two inputs: its distance d in [0, W]
(sets ZE, PS, PM) and its bearing theta in [-90 deg, 90 deg] (sets NM, NS, ZE, PS, PM, positive
on the robot's left). The paper's two rule tables map every (distance, angle) pair to a speed set
(ZE, PS, PM over [0, v_max]) and a turn-rate set (NM .. PM over [-w_max, w_max], negative =
clockwise). For an obstacle dead ahead (angle ZE) the turn table offers a pair ("NM or PM",
"NS or PS"); the avoider takes the side of the next waypoint so that dodging and goal seeking
agree (waypoint left, y > 0: positive set; right: negative; exactly ahead: ``ahead_side``).

Inference is max-min (Mamdani): a reading fires a rule with strength
``min(mu_dist(d), mu_angle(theta))``; a rule's strength is the max over readings, an output set's
height the max over the rules that name it. The aggregated output is the max of the clipped
output sets and is defuzzified by centre of area, integrated with the trapezoid rule over a
sampled universe. The output curves are sampled once at construction, so a call is a handful of
array operations on a (3, 5, n) strength block: no Python loop over readings.

Membership defaults (the paper gives them only as figures; these are our choices)
-------------------------------------------------------------------------------
Every set is a trapezoid ``(a, b, c, d)``: 1 on [b, c], linear on [a, b] and [c, d], 0 beyond,
except that an edge with no width is open: ``a == b`` means 1 for all x <= c, ``c == d`` 1 for
all x >= b. That is how the edge sets saturate; output sets only ever see their universe. The input sets form Ruspini partitions (memberships
sum to 1 everywhere on the universe), so any reading in the window fires at least one rule and
a reading at the peak of one set fires only the rule of that set pair.

* Distance, in fractions of W: ZE (0, 0, .5, .75), PS (.5, .75, .75, 1), PM (.75, 1, 1, 1).
  Ranges are measured from the robot centre, so with W = 2R everything closer than R is contact:
  ZE is saturated up to R (and below, for a sensor mounted ahead of the centre), PS peaks at half
  a radius of clearance (1.5R) and PM at the window edge, one full radius of clearance.
* Angle, in degrees: ZE (-30, 0, 0, 30), PS (0, 30, 30, 60), PM (30, 60, 90, 90), NS/NM mirrored.
  A reading at distance 2R and bearing 30 deg lies R to the side: the edge of the corridor the
  robot's disc sweeps. So ZE means "in the way", PS "at the corridor edge" and PM (beyond 60 deg)
  "beside the robot".
* Speed, in fractions of v_max: ZE (0, 0, 0, .25), PS (.25, .5, .5, .75), PM (.75, 1, 1, 1).
  Turn, in fractions of w_max: NM (-1, -1, -1, -.75), NS (-.75, -.5, -.5, -.25),
  ZE (-.25, 0, 0, .25), PS and PM mirrored. Adjacent, non-overlapping triangles: the centroid of
  one set alone is its label (ZE speed -> v_max/12, a creep while turning away; PS -> v_max/2;
  PM -> 11/12 v_max; NS/PS turn -> -/+ w_max/2, NM/PM -> -/+ 11/12 w_max), and the crisp output is
  a blend of those labels weighted by the clipped areas, which keeps the behaviour readable.

Readings that are not finite, <= 0, beyond W or behind the robot (|theta| > 90 deg, outside
the angle universe; driving forward does not approach them) are ignored. With no reading left
the avoider makes no demand: v = v_max, w = 0, ``active`` False.

Behaviour worth knowing (it follows from the tables and max aggregation, not from the shapes)
-----------------------------------------------------------------------------------------------
Each rule's strength is a max over all readings, so distant free-side readings compete with a
close obstacle ahead instead of being outvoted: a flat wall square ahead at contact distance
fires speed ZE (readings ahead) *and* speed PM (readings near 60 deg at the window edge) at full
strength, giving v ~ v_max / 2, and its symmetric NS/PS columns cancel, giving w ~ 0. Only the
ZE column follows the waypoint. A small obstacle ahead does stop the robot (v ~ v_max / 12).
Callers that must never touch a wall keep their own guard on ``nearest``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Literal

import numpy as np
from navd.errors import NavdValueError
from navd.robot import PIONEER, RobotGeometry

__all__ = [
    "ANGLE_SETS",
    "DISTANCE_SETS",
    "SPEED_SETS",
    "SPEED_TABLE",
    "TURN_SETS",
    "TURN_TABLE",
    "AvoidResult",
    "Avoider",
    "FuzzyConfig",
    "FuzzyConfigError",
    "FuzzyInputError",
    "RuleFiring",
    "trapezoid",
]

Trap = tuple[float, float, float, float]

DISTANCE_SETS: tuple[str, ...] = ("ZE", "PS", "PM")
# Column order of the paper's tables: left-most column is PM (far left).
ANGLE_SETS: tuple[str, ...] = ("PM", "PS", "ZE", "NS", "NM")
SPEED_SETS: tuple[str, ...] = ("ZE", "PS", "PM")
TURN_SETS: tuple[str, ...] = ("NM", "NS", "ZE", "PS", "PM")


def _table(rows: dict[str, tuple[object, ...]]) -> Mapping[str, Mapping[str, object]]:
    return MappingProxyType(
        {d: MappingProxyType(dict(zip(ANGLE_SETS, cells, strict=True))) for d, cells in rows.items()}
    )


# Table 1 (speed): SPEED_TABLE[distance][angle] -> speed set.
SPEED_TABLE: Mapping[str, Mapping[str, str]] = _table(
    {
        "ZE": ("PS", "ZE", "ZE", "ZE", "PS"),
        "PS": ("PS", "ZE", "ZE", "ZE", "PS"),
        "PM": ("PM", "PS", "ZE", "PS", "PM"),
    }
)  # type: ignore[assignment]

# Table 2 (turn-rate): TURN_TABLE[distance][angle] -> turn set, or for the ZE column the pair
# (negative alternative, positive alternative) chosen by the waypoint's side.
TURN_TABLE: Mapping[str, Mapping[str, str | tuple[str, str]]] = _table(
    {
        "ZE": ("NS", "NM", ("NM", "PM"), "PM", "PS"),
        "PS": ("ZE", "NS", ("NM", "PM"), "PS", "ZE"),
        "PM": ("ZE", "NS", ("NS", "PS"), "PS", "ZE"),
    }
)  # type: ignore[assignment]


class FuzzyConfigError(NavdValueError):
    """A FuzzyConfig value is out of range or a membership set is malformed."""


class FuzzyInputError(NavdValueError):
    """The scan or the waypoint handed to the avoider is malformed."""


_D30, _D60, _D90 = math.radians(30.0), math.radians(60.0), math.radians(90.0)
# A reading exactly on a set's foot can come out a rounding error above 0 (fused multiply-add in
# the edge product); such a rule has not fired.
_FIRE_EPS = 1e-9


@dataclass(frozen=True)
class FuzzyConfig:
    """Avoider parameters. Membership sets are trapezoids (a, b, c, d); see the module doc.

    Distance sets are in fractions of the window, angle sets in radians, speed sets in fractions
    of v_max and turn sets in fractions of w_max, so changing R, v_max or w_max rescales them.
    R itself is the robot's (navd.robot.RobotGeometry.radius), given to the Avoider.
    """

    window_factor: float = 2.0
    v_max: float = 0.3
    w_max: float = 1.0
    dist_ze: Trap = (0.0, 0.0, 0.5, 0.75)
    dist_ps: Trap = (0.5, 0.75, 0.75, 1.0)
    dist_pm: Trap = (0.75, 1.0, 1.0, 1.0)
    angle_pm: Trap = (_D30, _D60, _D90, _D90)
    angle_ps: Trap = (0.0, _D30, _D30, _D60)
    angle_ze: Trap = (-_D30, 0.0, 0.0, _D30)
    angle_ns: Trap = (-_D60, -_D30, -_D30, 0.0)
    angle_nm: Trap = (-_D90, -_D90, -_D60, -_D30)
    speed_ze: Trap = (0.0, 0.0, 0.0, 0.25)
    speed_ps: Trap = (0.25, 0.5, 0.5, 0.75)
    speed_pm: Trap = (0.75, 1.0, 1.0, 1.0)
    turn_nm: Trap = (-1.0, -1.0, -1.0, -0.75)
    turn_ns: Trap = (-0.75, -0.5, -0.5, -0.25)
    turn_ze: Trap = (-0.25, 0.0, 0.0, 0.25)
    turn_ps: Trap = (0.25, 0.5, 0.5, 0.75)
    turn_pm: Trap = (0.75, 1.0, 1.0, 1.0)
    samples: int = 201  # points per output universe (odd keeps 0 on the turn grid)
    ahead_side: Literal["left", "right"] = "left"  # ZE-column choice for a waypoint dead ahead

    def __post_init__(self) -> None:
        for name in ("window_factor", "v_max", "w_max"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise FuzzyConfigError(f"FuzzyConfig.{name} must be a finite number > 0, got {value!r}")
        if not isinstance(self.samples, int) or self.samples < 21:
            raise FuzzyConfigError(f"FuzzyConfig.samples must be an int >= 21, got {self.samples!r}")
        if self.ahead_side not in ("left", "right"):
            raise FuzzyConfigError(
                f"FuzzyConfig.ahead_side must be 'left' or 'right', got {self.ahead_side!r}"
            )
        for f in fields(self):
            if f.name.startswith(("dist_", "angle_", "speed_", "turn_")):
                _check_trap(f.name, getattr(self, f.name))


def _check_trap(name: str, p: object) -> None:
    try:
        vals = tuple(float(v) for v in p)  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        raise FuzzyConfigError(f"FuzzyConfig.{name} must be 4 numbers (a, b, c, d), got {p!r}") from None
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise FuzzyConfigError(f"FuzzyConfig.{name} must be 4 finite numbers (a, b, c, d), got {p!r}")
    a, b, c, d = vals
    if not (a <= b <= c <= d) or a == d:
        raise FuzzyConfigError(f"FuzzyConfig.{name} needs a <= b <= c <= d and a < d, got {p!r}")


@dataclass(frozen=True)
class RuleFiring:
    distance: str
    angle: str
    speed: str
    turn: str  # the ZE-column alternative already resolved
    strength: float


@dataclass(frozen=True)
class AvoidResult:
    v: float  # m/s
    w: float  # rad/s, CCW positive
    active: bool  # any rule fired (with the default sets: any reading within the window)
    nearest: float  # nearest counted reading within the window (inf if none)
    rules: tuple[RuleFiring, ...]  # fired rules (strength > 1e-9), strongest first
    v_limit: float = math.inf   # no speed cap of its own (the node adds the guard's): navd.navigator.AvoidInput
    controller: str = "fuzzy"
    ok: bool = True


_OPEN_EDGE = 1e6   # stands for +inf in the edge matrix (see Avoider.__init__)


def _edges(params: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Slope and offset of each trapezoid's rising and falling edge: mu = min(x*s + o) clipped.

    An open edge gets slope 0 and offset +inf: it saturates without ever forming 0 * inf = nan.
    """
    a, b, c, d = (params[:, i].astype(float) for i in range(4))
    open_l, open_r = b == a, d == c
    s_l = np.where(open_l, 0.0, 1.0 / np.where(open_l, 1.0, b - a))
    s_r = np.where(open_r, 0.0, -1.0 / np.where(open_r, 1.0, d - c))
    o_l = np.where(open_l, np.inf, -(a * s_l))
    o_r = np.where(open_r, np.inf, -(d * s_r))
    return s_l, o_l, s_r, o_r


def _membership(x: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Memberships (k, n) of x (n,) in k trapezoids (k, 4)."""
    s_l, o_l, s_r, o_r = (e[:, None] for e in _edges(params))
    out: np.ndarray = np.clip(np.minimum(x * s_l + o_l, x * s_r + o_r), 0.0, 1.0)
    return out


def trapezoid(x: np.ndarray, abcd: Trap) -> np.ndarray:
    """Membership of x in one trapezoid set (same conventions as the avoider's sets)."""
    _check_trap("abcd", abcd)
    out: np.ndarray = _membership(np.asarray(x, dtype=float).ravel(), np.asarray([abcd], dtype=float))[0]
    return out


def _trapz_weights(u: np.ndarray) -> np.ndarray:
    w = np.empty_like(u)
    du = np.diff(u)
    w[0], w[-1] = du[0] / 2, du[-1] / 2
    w[1:-1] = (du[:-1] + du[1:]) / 2
    return w


def _sets(cfg: FuzzyConfig, prefix: str, names: tuple[str, ...]) -> np.ndarray:
    return np.array([getattr(cfg, f"{prefix}_{s.lower()}") for s in names], dtype=float)


class Avoider:
    """Callable max-min / centre-of-area avoider; construct once, call per scan.

    Everything that does not depend on the scan is precomputed here, so that a call is about
    twenty numpy operations whatever the scan length:

    * the 8 input sets' 16 edges as one (16, 3) matrix E of (slope on range, slope on angle,
      offset), so the unclipped memberships of all readings X = [ranges; angles; 1] (3, n) are
      the elementwise min of the two halves of ``E @ X``;
    * for each of the 15 rules (cell k = i_dist * 5 + j_angle) the sampled curves of its speed
      and turn consequents, (15, 2, samples), one block per waypoint side. Clipping each cell's
      curves by its strength and taking the max over cells is exactly the max-min aggregation
      (max over the rules naming a set of min(strength, curve) = min(max strength, curve));
    * trapezoid-rule weights for the two centre-of-area integrals.
    """

    def __init__(self, cfg: FuzzyConfig = FuzzyConfig(), geometry: RobotGeometry = PIONEER) -> None:
        if not isinstance(cfg, FuzzyConfig):
            raise FuzzyConfigError(f"Avoider needs a FuzzyConfig, got {type(cfg).__name__}")
        if not isinstance(geometry, RobotGeometry):
            raise FuzzyConfigError(f"Avoider needs a RobotGeometry, got {type(geometry).__name__}")
        self.cfg = cfg
        self.geometry = geometry
        #: Avoidance window (m): readings at or closer than this count (window_factor * R).
        self.window = cfg.window_factor * geometry.radius
        self._window = self.window
        nd, na = len(DISTANCE_SETS), len(ANGLE_SETS)
        ni = nd + na

        s_l, o_l, s_r, o_r = (
            np.concatenate(pair)
            for pair in zip(
                _edges(_sets(cfg, "dist", DISTANCE_SETS) * self.window),
                _edges(_sets(cfg, "angle", ANGLE_SETS)),
            )
        )
        var = np.repeat([0, 1], [nd, na])  # which row of X each set reads
        # Columns: range, angle, 1 (the offset rides on a row of ones, saving an addition).
        e = np.zeros((2 * ni, 3))
        e[np.arange(ni), var] = s_l
        e[ni + np.arange(ni), var] = s_r
        # An open edge's +inf offset becomes a large finite one here: a BLAS matmul may form
        # 0 * inf = nan while blocking the product (seen as NaN reaching the inference), and any
        # value far above 1 saturates the same way once min() with the other edge is taken.
        e[:, 2] = np.minimum(np.concatenate([o_l, o_r]), _OPEN_EDGE)
        self._edge_matrix = e
        self._ones = np.ones(361)
        self._ni, self._nd = ni, nd

        # The turn grid is built from one half so it is exactly symmetric (mirror property of w);
        # both universes share the length so the two aggregations run as one block.
        half = np.linspace(0.0, 1.0, cfg.samples // 2 + 1)
        unit = np.concatenate([-half[:0:-1], half])
        u_v = (unit + 1.0) * (cfg.v_max / 2.0)
        u_w = unit * cfg.w_max
        curves_v = _membership(u_v, _sets(cfg, "speed", SPEED_SETS) * cfg.v_max)
        curves_w = _membership(u_w, _sets(cfg, "turn", TURN_SETS) * cfg.w_max)
        for label, rows, set_names in (("speed", curves_v, SPEED_SETS), ("turn", curves_w, TURN_SETS)):
            for s, row in zip(set_names, rows):
                if not row.any():
                    raise FuzzyConfigError(
                        f"FuzzyConfig.{label}_{s.lower()} is narrower than the output sampling "
                        "or lies outside its universe; widen it or raise samples"
                    )
        wt_v, wt_w = _trapz_weights(u_v), _trapz_weights(u_w)
        # Columns: (moment_v, area_v, moment_w, area_w).
        self._weights = np.stack([wt_v * u_v, wt_v, wt_w * u_w, wt_w], axis=1)

        cells = [(d, a) for d in DISTANCE_SETS for a in ANGLE_SETS]
        self._cells = cells
        self._speed_of = [SPEED_TABLE[d][a] for d, a in cells]
        self._turn_of: dict[int, list[str]] = {}
        self._cell_curves: dict[int, np.ndarray] = {}
        for side in (-1, 1):
            names: list[str] = []
            for d, a in cells:
                t = TURN_TABLE[d][a]
                names.append(t if isinstance(t, str) else t[0 if side < 0 else 1])
            block = np.empty((len(cells), 2, unit.size))
            for k, (sv, tw) in enumerate(zip(self._speed_of, names)):
                block[k, 0] = curves_v[SPEED_SETS.index(sv)]
                block[k, 1] = curves_w[TURN_SETS.index(tw)]
            self._turn_of[side] = names
            self._cell_curves[side] = block
        self._ahead = 1 if cfg.ahead_side == "left" else -1
        self._idle = AvoidResult(v=float(cfg.v_max), w=0.0, active=False, nearest=math.inf, rules=())

    def _side(self, waypoint: tuple[float, float]) -> int:
        try:
            x, y = waypoint
            x, y = float(x), float(y)
        except (TypeError, ValueError):
            raise FuzzyInputError(f"waypoint must be (x, y) in the robot frame, got {waypoint!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise FuzzyInputError(f"waypoint must be finite, got {waypoint!r}")
        if y > 0.0:
            return 1
        if y < 0.0:
            return -1
        return self._ahead

    def __call__(
        self, ranges: np.ndarray, angles: np.ndarray, waypoint: tuple[float, float]
    ) -> AvoidResult:
        side = self._side(waypoint)
        r = np.asarray(ranges, dtype=float)
        a = np.asarray(angles, dtype=float)
        if r.ndim != 1 or a.shape != r.shape:
            raise FuzzyInputError(
                f"ranges and angles must be 1-D arrays of equal length, got shapes {r.shape} and {a.shape}"
            )
        # NaN compares False, so the mask also drops non-finite readings (and no 0 * nan reaches
        # the edge-matrix product below).
        keep = (r > 0.0) & (r <= self._window) & (np.abs(a) <= _D90 + 1e-9)
        rk = r[keep]
        n = rk.size
        if n == 0:
            return self._idle
        nearest = float(rk.min())
        if n > self._ones.size:
            self._ones = np.ones(n)
        lin = self._edge_matrix @ np.array((rk, a[keep], self._ones[:n]))  # (16, n)
        ni, nd = self._ni, self._nd
        mu = np.minimum(lin[:ni], lin[ni:])  # (8, n) unclipped: > 1 on plateaus, < 0 outside
        strength = np.minimum(mu[:nd, None, :], mu[None, nd:, :]).max(axis=2).ravel()  # (15,)
        # The strengths are not clipped to [0, 1]: min() with a curve <= 1 caps them anyway, and
        # a cell with strength <= 0 only adds values <= 0, which lose the max to the >= 0 values
        # of any fired cell. Only the reported strengths are clamped.
        sl = strength.tolist()
        fired_k = [k for k, s in enumerate(sl) if s > _FIRE_EPS]
        if not fired_k:
            return AvoidResult(v=float(self.cfg.v_max), w=0.0, active=False, nearest=nearest, rules=())
        agg = np.minimum(strength[:, None, None], self._cell_curves[side]).max(axis=0)  # (2, samples)
        (mv, av, _, _), (_, _, mw, aw) = (agg @ self._weights).tolist()

        cells, speed_of, turn_of = self._cells, self._speed_of, self._turn_of[side]
        fired = [
            RuleFiring(cells[k][0], cells[k][1], speed_of[k], turn_of[k], min(sl[k], 1.0))
            for k in fired_k
        ]
        fired.sort(key=_by_strength)  # stable: ties keep table order
        return AvoidResult(v=mv / av, w=mw / aw, active=True, nearest=nearest, rules=tuple(fired))


def _by_strength(f: RuleFiring) -> float:
    return -f.strength
