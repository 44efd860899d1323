"""Tests for navd.fuzzy: the paper's rule tables, max-min/centroid inference, symmetry."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest
import skfuzzy as fuzz
from hypothesis import given, settings
from hypothesis import strategies as st

from navd.fuzzy import (
    ANGLE_SETS,
    DISTANCE_SETS,
    SPEED_TABLE,
    TURN_TABLE,
    Avoider,
    FuzzyConfig,
    trapezoid,
)
from navd.robot import RobotGeometry

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data"

CFG = FuzzyConfig()
R = RobotGeometry().radius     # the robot's radius: the avoider's window is 2R
AV = Avoider(CFG)
TOL_V = 1e-3 * CFG.v_max  # sampled output universe vs. skfuzzy's finer one
TOL_W = 1e-3 * CFG.w_max

# The paper's tables as printed: rows distance ZE, PS, PM; columns angle PM PS ZE NS NM.
PAPER_SPEED = """
ZE: PS ZE ZE ZE PS
PS: PS ZE ZE ZE PS
PM: PM PS ZE PS PM
"""
PAPER_TURN = """
ZE: NS NM NM|PM PM PS
PS: ZE NS NM|PM PS ZE
PM: ZE NS NS|PS PS ZE
"""


def _parse(text: str) -> dict[str, dict[str, object]]:
    out = {}
    for line in text.strip().splitlines():
        row, cells = line.split(":")
        vals = [tuple(c.split("|")) if "|" in c else c for c in cells.split()]
        out[row] = dict(zip(["PM", "PS", "ZE", "NS", "NM"], vals))
    return out


def _set(prefix: str, name: str) -> tuple[float, ...]:
    return getattr(CFG, f"{prefix}_{name.lower()}")


def _peak(p: tuple[float, ...]) -> float:
    return (p[1] + p[2]) / 2


def _centroid(p: tuple[float, ...], scale: float) -> float:
    """Exact centre of area of the trapezoid (a, b, c, d) * scale."""
    a, b, c, d = (v * scale for v in p)
    return ((d * d + c * d + c * c) - (a * a + a * b + b * b)) / (3 * (d + c - a - b))


def _turn_for(dist: str, angle: str, side: int) -> str:
    t = TURN_TABLE[dist][angle]
    return t if isinstance(t, str) else t[0 if side < 0 else 1]


# ---------------------------------------------------------------- tables


def test_tables_are_the_papers():
    assert {d: dict(r) for d, r in SPEED_TABLE.items()} == _parse(PAPER_SPEED)
    assert {d: dict(r) for d, r in TURN_TABLE.items()} == _parse(PAPER_TURN)


def test_tables_are_read_only():
    with pytest.raises(TypeError):
        SPEED_TABLE["ZE"]["ZE"] = "PM"  # type: ignore[index]


CELLS = [
    (d, a, side)
    for d in DISTANCE_SETS
    for a in ANGLE_SETS
    for side in ((-1, 1) if a == "ZE" else (1,))
]


@pytest.mark.parametrize("dist,angle,side", CELLS)
def test_each_cell_fires_as_written(dist, angle, side):
    r = _peak(_set("dist", dist)) * AV.window
    theta = _peak(_set("angle", angle))
    res = AV(np.array([r]), np.array([theta]), (1.0, 0.7 * side))
    assert res.active
    assert len(res.rules) == 1
    rule = res.rules[0]
    speed, turn = SPEED_TABLE[dist][angle], _turn_for(dist, angle, side)
    assert (rule.distance, rule.angle, rule.speed, rule.turn) == (dist, angle, speed, turn)
    assert rule.strength == pytest.approx(1.0, abs=1e-12)
    # A single rule at full strength defuzzifies to the centroid of its output sets.
    assert res.v == pytest.approx(_centroid(_set("speed", speed), CFG.v_max), abs=1e-3 * CFG.v_max)
    assert res.w == pytest.approx(_centroid(_set("turn", turn), CFG.w_max), abs=1e-3 * CFG.w_max)
    assert res.nearest == r


def test_output_labels_in_order():
    # ZE < PS < PM for speed; NM < NS < ZE < PS < PM for turn, as the peak cells show.
    by_set = {}
    for d in DISTANCE_SETS:
        for a in ANGLE_SETS:
            res = AV(np.array([_peak(_set("dist", d)) * AV.window]), np.array([_peak(_set("angle", a))]), (1, 1))
            by_set.setdefault(("v", res.rules[0].speed), set()).add(round(res.v, 9))
            by_set.setdefault(("w", res.rules[0].turn), set()).add(round(res.w, 9))
    assert all(len(v) == 1 for v in by_set.values())
    v = {k[1]: next(iter(s)) for k, s in by_set.items() if k[0] == "v"}
    w = {k[1]: next(iter(s)) for k, s in by_set.items() if k[0] == "w"}
    assert v["ZE"] < v["PS"] < v["PM"] <= CFG.v_max
    assert w["NM"] < w["NS"] < w["ZE"] < w["PS"] < w["PM"]
    assert w["ZE"] == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------- behaviour


def _cluster(centre_deg: float, half_width_deg: float, dist: float, step_deg: float = 0.5):
    ang = np.radians(np.arange(-90.0, 90.0 + step_deg / 2, step_deg))
    rng = np.full(ang.shape, 8.0)
    sel = np.abs(np.degrees(ang) - centre_deg) <= half_width_deg
    rng[sel] = dist
    return rng, ang


@pytest.mark.parametrize(
    "centre,dist_r",
    [(c, d) for c in (-45, -30) for d in (0.8, 1.2, 1.6, 1.9)] + [(-70, 0.8), (-70, 1.2)],
)
def test_obstacle_on_right_turns_left_and_vice_versa(centre, dist_r):
    r, a = _cluster(centre, 5, dist_r * R)
    # Waypoint on the obstacle's side: the turn must come from the side rules, not the goal.
    right = AV(r, a, (1.0, -0.5))
    assert right.active and right.w > 0.05
    left = AV(r[::-1], -a[::-1], (1.0, 0.5))
    assert left.active and left.w < -0.05


@pytest.mark.parametrize("dist_r", [1.6, 1.9])
def test_obstacle_beside_and_clear_does_not_turn(dist_r):
    # Table 2, NM/PM columns: only a touching obstacle beside the robot turns it away.
    r, a = _cluster(-75, 10, dist_r * R)
    res = AV(r, a, (1.0, -0.5))
    assert res.active and abs(res.w) < 1e-9 and res.v > 0.5 * CFG.v_max


@pytest.mark.parametrize("centre", [-20, -10])
@pytest.mark.parametrize("dist_r", [0.8, 1.2, 1.6, 1.9])
def test_obstacle_slightly_right_with_goal_left_turns_left(centre, dist_r):
    # Partly "ahead" (ZE angle): the side rules and the waypoint's choice then agree.
    r, a = _cluster(centre, 5, dist_r * R)
    assert AV(r, a, (1.0, 0.5)).w > 0.05
    assert AV(r[::-1], -a[::-1], (1.0, -0.5)).w < -0.05


def test_close_obstacle_ahead_slows_to_near_zero():
    for d in (0.3, 0.6, 0.9, 1.1):
        r, a = _cluster(0, 15, d * R)
        res = AV(r, a, (2.0, 0.0))
        assert res.active
        assert 0 < res.v < 0.1 * CFG.v_max, d
        assert res.w > 0  # toward the documented default side for "dead ahead"


def test_head_on_wall_limitation_as_documented():
    # The module doc says: a flat wall square ahead at contact distance gives v ~ v_max/2 and
    # w ~ 0 (free-side readings fire speed PM; the NS/PS columns cancel). Keep doc and code in step.
    a = np.radians(np.linspace(-90, 90, 361))
    r = R / np.maximum(np.cos(a), 1e-9)
    res = AV(r, a, (1.0, 0.3))
    assert 0.35 * CFG.v_max < res.v < 0.65 * CFG.v_max
    assert abs(res.w) < 0.05 * CFG.w_max


def test_far_side_reading_keeps_speed():
    # An obstacle beside the robot at the window edge is no reason to slow down.
    r, a = _cluster(80, 5, 0.99 * AV.window)
    res = AV(r, a, (1.0, 0.0))
    assert res.active and res.v > 0.8 * CFG.v_max and abs(res.w) < 0.05


@pytest.mark.parametrize("dist_r", [0.5, 1.25, 1.75, 1.95])
def test_dead_ahead_turns_toward_waypoint_side(dist_r):
    r, a = np.array([dist_r * R]), np.array([0.0])
    assert AV(r, a, (1.0, 0.3)).w > 0
    assert AV(r, a, (1.0, -0.3)).w < 0
    assert AV(r, a, (-1.0, 2.0)).w > 0  # side is the sign of y, wherever x is
    # Exactly ahead: the documented default is left; configurable.
    assert AV(r, a, (1.0, 0.0)).w > 0
    assert Avoider(FuzzyConfig(ahead_side="right"))(r, a, (1.0, 0.0)).w < 0
    res_l, res_r = AV(r, a, (1.0, 0.3)), AV(r, a, (1.0, -0.3))
    assert res_l.v == res_r.v and res_l.w == pytest.approx(-res_r.w, abs=1e-12)


def test_nothing_in_window_means_no_demand():
    a = np.radians(np.linspace(-90, 90, 361))
    scans = [
        np.full(361, AV.window * 1.001),
        np.full(361, np.nan),
        np.full(361, np.inf),
        np.zeros(361),
        np.full(361, -0.1),
        np.where(np.arange(361) % 2 == 0, np.nan, 81.91),
    ]
    for r in scans:
        res = AV(r, a, (1.0, 0.2))
        assert not res.active
        assert res.v == CFG.v_max and res.w == 0.0
        assert res.rules == () and res.nearest == math.inf
    empty = AV(np.zeros(0), np.zeros(0), (1.0, 0.0))
    assert not empty.active and empty.v == CFG.v_max and empty.w == 0.0


def test_window_edge_is_inclusive_and_follows_config():
    r, a = np.array([AV.window]), np.array([math.radians(75)])
    assert AV(r, a, (1, 0)).active
    assert not AV(r * (1 + 1e-9), a, (1, 0)).active
    big = Avoider(FuzzyConfig(window_factor=1.5), RobotGeometry(radius=0.4))
    assert big(np.array([0.59]), np.array([0.0]), (1, 0)).active
    assert not big(np.array([0.61]), np.array([0.0]), (1, 0)).active


def test_readings_behind_the_robot_are_ignored():
    res = AV(np.array([0.2, 0.2]), np.radians([120.0, -150.0]), (1, 0))
    assert not res.active


def test_invalid_readings_are_dropped_not_fatal():
    r, a = _cluster(-30, 5, 0.35)
    clean = AV(r, a, (1, 0.2))
    dirty_r = np.concatenate([r, [np.nan, -1.0, 0.0, np.inf, 0.3]])
    dirty_a = np.concatenate([a, [0.0, 0.0, 0.0, 0.0, np.nan]])
    dirty = AV(dirty_r, dirty_a, (1, 0.2))
    assert (dirty.v, dirty.w, dirty.rules) == (clean.v, clean.w, clean.rules)


def test_nearest_and_rule_order():
    r, a = _cluster(-30, 20, 0.4)
    r[175] = 0.31  # 2.5 deg right, closest
    res = AV(r, a, (1, 0.2))
    assert res.nearest == 0.31
    strengths = [f.strength for f in res.rules]
    assert strengths == sorted(strengths, reverse=True)
    assert all(0 < s <= 1 for s in strengths)
    assert len({(f.distance, f.angle) for f in res.rules}) == len(res.rules)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"v_max": -1.0},
        {"w_max": float("nan")},
        {"window_factor": float("inf")},
        {"samples": 5},
        {"ahead_side": "up"},
        {"dist_ps": (0.5, 0.4, 0.75, 1.0)},
        {"angle_ze": (0.0, 0.0, 0.0, 0.0)},
        {"turn_ze": (0.0, 0.1, 0.2)},
        {"speed_ps": (0.0, 0.1, float("nan"), 0.3)},
    ],
)
def test_bad_config_is_a_value_error(kwargs):
    with pytest.raises(ValueError):
        Avoider(FuzzyConfig(**kwargs))


def test_a_robot_without_a_radius_is_refused():
    # R is the robot's geometry now (navd.robot), checked where it is built
    with pytest.raises(ValueError, match="radius"):
        Avoider(CFG, RobotGeometry(radius=0.0))


def test_output_set_outside_universe_is_rejected():
    with pytest.raises(ValueError, match="speed_pm"):
        Avoider(FuzzyConfig(speed_pm=(1.2, 1.3, 1.3, 1.4)))


@pytest.mark.parametrize(
    "ranges,angles,wp",
    [
        (np.ones(3), np.ones(4), (1, 0)),
        (np.ones((2, 3)), np.ones((2, 3)), (1, 0)),
        (np.ones(3), np.ones(3), (1, float("nan"))),
        (np.ones(3), np.ones(3), (1,)),
        (np.ones(3), np.ones(3), "ahead"),
        (np.array(["a", "b"]), np.ones(2), (1, 0)),
    ],
)
def test_bad_input_is_a_value_error(ranges, angles, wp):
    with pytest.raises(ValueError):
        AV(ranges, angles, wp)


def test_trapezoid_helper_shapes():
    x = np.array([-1.0, 0.0, 0.25, 0.5, 0.75, 1.0, 2.0])
    assert trapezoid(x, (0.0, 0.5, 0.5, 1.0)).tolist() == [0, 0, 0.5, 1, 0.5, 0, 0]
    assert trapezoid(x, (0.0, 0.0, 0.5, 1.0)).tolist() == [1, 1, 1, 1, 0.5, 0, 0]  # open left
    assert trapezoid(x, (0.0, 0.5, 1.0, 1.0)).tolist() == [0, 0, 0.5, 1, 1, 1, 1]  # open right


# ---------------------------------------------------------------- oracle


def _oracle(ranges, angles, waypoint, cfg=CFG):
    """Max-min + centroid built from scikit-fuzzy primitives, one rule at a time."""
    r, a = np.asarray(ranges, float), np.asarray(angles, float)
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(r) & np.isfinite(a) & (r > 0) & (r <= cfg.window_factor * R) & (np.abs(a) <= math.pi / 2)
    r, a = r[keep], a[keep]
    if r.size == 0:
        return None
    mu_d = {s: fuzz.trapmf(r, np.array(_set("dist", s)) * cfg.window_factor * R) for s in DISTANCE_SETS}
    mu_a = {s: fuzz.trapmf(a, np.array(_set("angle", s))) for s in ANGLE_SETS}
    side = 1 if waypoint[1] > 0 else -1 if waypoint[1] < 0 else (1 if cfg.ahead_side == "left" else -1)
    u_v = np.linspace(0, cfg.v_max, 4001)
    u_w = np.linspace(-cfg.w_max, cfg.w_max, 4001)
    agg_v, agg_w = np.zeros_like(u_v), np.zeros_like(u_w)
    strengths = {}
    for d in DISTANCE_SETS:
        for an in ANGLE_SETS:
            s = float(np.max(np.fmin(mu_d[d], mu_a[an])))
            strengths[(d, an)] = s
            out_v = fuzz.trapmf(u_v, np.array(_set("speed", SPEED_TABLE[d][an])) * cfg.v_max)
            out_w = fuzz.trapmf(u_w, np.array(_set("turn", _turn_for(d, an, side))) * cfg.w_max)
            agg_v = np.fmax(agg_v, np.fmin(s, out_v))
            agg_w = np.fmax(agg_w, np.fmin(s, out_w))
    if not agg_v.any():
        return None
    return fuzz.defuzz(u_v, agg_v, "centroid"), fuzz.defuzz(u_w, agg_w, "centroid"), strengths


def _check_against_oracle(r, a, wp):
    res = AV(r, a, wp)
    ref = _oracle(r, a, wp)
    if ref is None:
        assert not res.active
        return False
    v, w, strengths = ref
    assert res.active
    assert res.v == pytest.approx(v, abs=TOL_V)
    assert res.w == pytest.approx(w, abs=TOL_W)
    fired = {(f.distance, f.angle): f.strength for f in res.rules}
    assert fired.keys() == {k for k, s in strengths.items() if s > 1e-9}
    for k, s in fired.items():
        assert s == pytest.approx(strengths[k], abs=1e-9)
    return True


@pytest.mark.parametrize("seed", range(40))
def test_matches_skfuzzy_on_random_scans(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 362))
    a = np.sort(rng.uniform(-math.pi / 2, math.pi / 2, n))
    r = rng.uniform(0.02, 1.0, n)
    r[rng.random(n) < 0.05] = np.nan
    wp = (float(rng.uniform(-3, 3)), float(rng.choice([-1, 1]) * rng.uniform(0.01, 3)))
    assert _check_against_oracle(r, a, wp) == bool(np.any((r <= AV.window) & (r > 0)))


def _carmen_scans(name: str, limit: int):
    path = DATA / "carmen-radish-corrected" / name
    if not path.exists():
        pytest.skip("../shared/data not present")
    out = []
    with gzip.open(path, "rt") as fh:
        for line in fh:
            if line.startswith("FLASER"):
                parts = line.split()
                n = int(parts[1])
                out.append(np.array(parts[2 : 2 + n], dtype=float))
                if len(out) >= limit:
                    break
    return out


def test_real_sick_scans_match_skfuzzy_and_stay_in_bounds():
    scans = _carmen_scans("freiburg-079-corrected.log.gz", 1500)
    active = 0
    for i, r in enumerate(scans):
        a = np.radians(-90 + np.arange(r.size) * 180.0 / r.size)
        wp = (2.0, 0.5 if i % 2 else -0.5)
        res = AV(r, a, wp)
        assert 0 <= res.v <= CFG.v_max and -CFG.w_max <= res.w <= CFG.w_max
        assert res.active == bool(np.any(r <= AV.window))
        if res.active:
            active += 1
            if active <= 40:  # the oracle is slow; a sample suffices
                assert _check_against_oracle(r, a, wp)
    assert active > 0  # the log does come within 2R of something


# ---------------------------------------------------------------- properties

readings = st.lists(
    st.tuples(
        st.one_of(st.floats(0.0, 1.0), st.sampled_from([np.nan, np.inf, -0.5, 0.0])),
        st.floats(-math.pi / 2, math.pi / 2),
    ),
    max_size=60,
)
side_y = st.floats(0.001, 5.0).flatmap(lambda y: st.sampled_from([y, -y]))


@settings(max_examples=100, deadline=None)
@given(readings, st.floats(-5, 5), side_y)
def test_outputs_within_bounds(rs, x, y):
    r = np.array([p[0] for p in rs], dtype=float)
    a = np.array([p[1] for p in rs], dtype=float)
    res = AV(r, a, (x, y))
    assert 0.0 <= res.v <= CFG.v_max
    assert -CFG.w_max <= res.w <= CFG.w_max
    assert res.active == bool(res.rules)
    if not res.active:
        assert res.v == CFG.v_max and res.w == 0.0


@settings(max_examples=100, deadline=None)
@given(readings, st.floats(-5, 5), side_y)
def test_mirror_symmetry(rs, x, y):
    r = np.array([p[0] for p in rs], dtype=float)
    a = np.array([p[1] for p in rs], dtype=float)
    res = AV(r, a, (x, y))
    mir = AV(r, -a, (x, -y))
    assert mir.v == pytest.approx(res.v, abs=1e-9)
    assert mir.w == pytest.approx(-res.w, abs=1e-9)
    assert mir.active == res.active and mir.nearest == res.nearest
