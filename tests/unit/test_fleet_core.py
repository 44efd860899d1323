"""navd.fleet: passage width, conflicts and the right of way, what the mapper and the controller get
of the other robots; the navigator's give-way hook; the simulator's robot-robot visibility and contact."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from navd import navigator as nav
from navd.fleet import (Advice, FleetConfig, FleetView, PassageWidth, Peer, conflict, footprint_points,
                        hit_mask, must_yield, thin_path)
from navd.navigator import GIVE_WAY, NavigatorConfig, Phase, Tick, step
from services.sim.world import Pose, World

RES = 0.05
CFG = FleetConfig(enabled=True)


def door_world() -> np.ndarray:
    """10 m x 6 m: a 0.1 m wall at x = 5 with a 1 m doorway at y 2.5-3.5 (the demo world's kind)."""
    occ = np.zeros((120, 200), dtype=bool)
    occ[:, 100:102] = True
    occ[50:70, 100:102] = False
    return occ


def line(*pts, step=0.05) -> np.ndarray:
    out = []
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, int(math.hypot(b[0] - a[0], b[1] - a[1]) / step))
        out += [(a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n) for k in range(n)]
    out.append(pts[-1])
    return np.array(out)


def robot(name, x, y, theta, goal, v=0.3, waiting=False, waiting_for=None, active=True) -> Peer:
    path = thin_path(line((x, y), *goal), (x, y), CFG.horizon_m, CFG.path_step_m) if active else np.zeros((0, 2))
    return Peer(name, x, y, theta, v, path=path, active=active, waiting=waiting, waiting_for=waiting_for)


WIDTH = PassageWidth(door_world(), RES, (0.0, 0.0), reach=CFG.narrow_width)


# -- passage width ------------------------------------------------------------------------------


def test_width_is_narrow_in_the_doorway_only():
    assert WIDTH(5.05, 3.0) == pytest.approx(1.0, abs=0.06)      # the doorway, across a thin wall
    assert WIDTH(5.05, 2.7) < CFG.narrow_width
    assert WIDTH(4.3, 3.0) == math.inf and WIDTH(7.0, 1.0) == math.inf   # the open rooms
    assert WIDTH(4.6, 1.0) == math.inf                            # beside one wall: not a passage
    corridor = np.zeros((60, 100), dtype=bool)
    corridor[:2, :] = corridor[-2:, :] = True                     # 2.8 m between its walls
    assert PassageWidth(corridor, RES, (0.0, 0.0), reach=2.0)(2.0, 1.5) == pytest.approx(2.8, abs=0.06)


def test_thin_path_starts_at_the_robot_and_keeps_the_horizon():
    p = thin_path(line((0.0, 0.0), (10.0, 0.0)), (2.02, 0.1), 3.0, 0.2)
    assert p[0, 0] == pytest.approx(2.0) and p[-1, 0] == pytest.approx(5.0)
    assert np.allclose(np.diff(p[:-1, 0]), 0.2)
    assert len(thin_path(np.zeros((0, 2)), (0, 0), 3.0, 0.2)) == 0


def test_conflict_is_the_first_point_within_reach():
    mine = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert conflict(mine, np.array([[2.0, 0.5]]), 0.7) == 2
    assert conflict(mine, np.array([[2.0, 5.0]]), 0.7) is None


# -- the right of way ---------------------------------------------------------------------------


def both(a: Peer, b: Peer, **kw) -> tuple[Advice, Advice]:
    return must_yield(a, [b], CFG, WIDTH, **kw), must_yield(b, [a], CFG, WIDTH, **kw)


def test_head_on_at_a_doorway_exactly_one_gives_way_the_lower_name_goes():
    a = robot("r1", 3.8, 3.0, 0.0, [(8.0, 3.0)])          # 1.25 m before the door, from the left
    b = robot("r2", 6.3, 3.0, math.pi, [(2.0, 3.0)])      # as far from it, from the right
    ya, yb = both(a, b)
    assert not ya.wait and yb.wait and yb.waiting_for == "r1", (ya, yb)
    assert "narrow" in yb.reason


def test_the_robot_nearer_the_doorway_goes_first_whatever_its_name():
    a = robot("r1", 2.8, 3.0, 0.0, [(8.0, 3.0)])          # 2.25 m from the door
    b = robot("r2", 5.9, 3.0, math.pi, [(2.0, 3.0)])      # 0.85 m from it
    ya, yb = both(a, b)
    assert ya.wait and ya.waiting_for == "r2" and not yb.wait
    # r1 stops only once the conflict is within yield_distance + R of it
    far = robot("r1", 0.5, 3.0, 0.0, [(8.0, 3.0)])
    assert not must_yield(far, [b], CFG, WIDTH).wait


def test_a_status_whose_path_zigzags_kilometres_away_costs_milliseconds():
    # 256 points (the message's cap) alternating between the doorway and 5 km off: the narrow-place
    # search sampled the whole 1 270 km every half cell (5e7 samples, minutes on the daemon's
    # loop: no velocity command went out)
    a = robot("r1", 3.8, 3.0, 0.0, [(8.0, 3.0)])
    pts = np.array([(5.0 + 0.01 * i, 3.0) if i % 2 else (5000.0, 3.0) for i in range(255)])
    forged = Peer("r0", 6.3, 3.0, math.pi, 0.3, path=pts, active=True)
    width = PassageWidth(door_world(), RES, (0.0, 0.0), reach=CFG.narrow_width)
    looked_up = []
    real = width.along
    width.along = lambda pts: (looked_up.append(len(pts)), real(pts))[1]
    adv = must_yield(a, [forged], CFG, width)
    # a path is read up to twice the shared horizon: a few hundred samples, not 5e7
    assert sum(looked_up) <= 4 * 2 * CFG.horizon_m / (0.5 * RES)
    assert np.count_nonzero(~np.isnan(width._grid)) + len(width._off) < 1000   # cells computed
    assert not adv.wait        # along its own path the doorway lies 10 km on: r1 is nearer and goes
    # the width along a path is the per-point width, each cell computed once
    dense = line((3.0, 3.0), (7.0, 3.2), (5.05, 2.6), step=0.01)
    assert np.array_equal(WIDTH.along(dense), np.array([WIDTH(float(x), float(y)) for x, y in dense]))


def test_following_through_a_doorway_the_one_ahead_is_not_stopped():
    ahead = robot("r2", 5.4, 3.0, math.pi, [(2.0, 3.0)])  # already past the doorway
    behind = robot("r1", 6.6, 3.05, math.pi, [(2.0, 3.1)])
    y_behind, y_ahead = both(behind, ahead)
    assert not y_ahead.wait


def test_a_peer_giving_way_to_me_never_makes_me_wait():
    a = robot("r2", 3.8, 3.0, 0.0, [(8.0, 3.0)])
    b = robot("r1", 6.3, 3.0, math.pi, [(2.0, 3.0)], waiting=True, waiting_for="r2")
    assert not must_yield(a, [b], CFG, WIDTH).wait


def test_in_the_open_nobody_waits():
    open_world = PassageWidth(np.zeros((120, 200), dtype=bool), RES, (0.0, 0.0), reach=CFG.narrow_width)
    a = robot("r1", 3.8, 3.0, 0.0, [(8.0, 3.0)])
    b = robot("r2", 6.3, 3.0, math.pi, [(2.0, 3.0)])
    assert not must_yield(a, [b], CFG, open_world).wait and not must_yield(b, [a], CFG, open_world).wait


def test_no_conflict_no_wait_and_parked_peers_are_not_rivals():
    a = robot("r1", 3.8, 3.0, 0.0, [(8.0, 3.0)])
    far = robot("r2", 8.0, 0.5, math.pi, [(9.5, 0.5)])
    parked = robot("r3", 6.3, 3.0, math.pi, [(2.0, 3.0)], v=0.0, active=False)
    assert not must_yield(a, [far, parked], CFG, WIDTH).wait
    idle = robot("r1", 3.8, 3.0, 0.0, [(8.0, 3.0)], active=False)
    assert not must_yield(idle, [robot("r0", 6.3, 3.0, math.pi, [(2.0, 3.0)])], CFG, WIDTH).wait


def test_the_wait_is_kept_while_the_conflict_lasts_then_ends_and_max_wait_caps_it():
    view = FleetView("r2", 0.275, CFG, WIDTH)
    a = robot("r1", 3.8, 3.0, 0.0, [(8.0, 3.0)])
    b = robot("r2", 6.3, 3.0, math.pi, [(2.0, 3.0)])
    view.update_peer(a)
    assert view.decide((b.x, b.y, b.theta), b.path, True, 10.0).wait and view.yields == 1
    # r1 in the doorway now: its distance no longer ties, but r2 keeps giving way (no flip-flop)
    view.update_peer(robot("r1", 4.9, 3.0, 0.0, [(8.0, 3.0)]))
    assert view.decide((b.x, b.y, b.theta), b.path, True, 12.0).wait and view.yields == 1
    # r1 through and gone by: no conflict, drive on
    view.update_peer(robot("r1", 8.0, 5.5, 0.0, [(9.0, 5.5)]))
    assert not view.decide((b.x, b.y, b.theta), b.path, True, 14.0).wait
    assert view.waited["r1"] == pytest.approx(4.0)
    short = FleetView("r2", 0.275, FleetConfig(enabled=True, max_wait_s=3.0), WIDTH)
    short.update_peer(a)
    assert short.decide((b.x, b.y, b.theta), b.path, True, 0.0).wait
    assert short.decide((b.x, b.y, b.theta), b.path, True, 2.0).wait
    assert not short.decide((b.x, b.y, b.theta), b.path, True, 3.5).wait   # left to the controller
    # made-up names, one after another in the doorway, each for max_wait_s: at most
    # max_total_wait_s in all for the goal
    capped = FleetView("r2", 0.275, FleetConfig(enabled=True, max_wait_s=3.0, max_total_wait_s=7.0), WIDTH)
    t, held = 0.0, 0.0
    for k in range(10):
        capped.update_peer(robot(f"ghost{k}", a.x, a.y, a.theta, [(8.0, 3.0)]))
        capped.peers = {f"ghost{k}": capped.peers[f"ghost{k}"]}   # the one before has gone
        for _ in range(8):
            if capped.decide((b.x, b.y, b.theta), b.path, True, t).wait:
                held += 0.5
            t += 0.5
    assert 6.5 <= held <= 8.0 and sum(capped.waited.values()) == pytest.approx(held, abs=0.5)


# -- what the mapper and the controller get ------------------------------------------------------


def test_hits_on_a_peer_disc_are_masked():
    angles = np.radians([-10.0, 0.0, 10.0, 60.0])
    ranges = np.array([2.0, 1.725, 2.0, 8.0])                # the middle one hits a disc at 2 m, r 0.275
    m = hit_mask((0.0, 0.0, 0.0), ranges, angles, 8.0, np.array([[2.0, 0.0, 0.275 + 0.15]]))
    assert m.tolist() == [True, True, True, False]            # no return (8 m) is never masked
    assert not hit_mask((0.0, 0.0, 0.0), ranges, angles, 8.0, np.zeros((0, 3))).any()


def test_footprints_are_outlines_in_the_robot_frame_now_and_ahead():
    p = Peer("r2", 2.0, 0.0, math.pi, 0.3)
    pts = footprint_points((0.0, 0.0, math.pi / 2), [p], CFG)
    assert pts.shape == (3 * CFG.outline_points, 2)         # now, half and full lead
    d = np.hypot(pts[:16, 0] - 0.0, pts[:16, 1] + 2.0)        # robot faces +y: the peer is on its right
    assert np.allclose(d, 0.275)
    assert footprint_points((0.0, 0.0, 0.0), [p], CFG, reach=1.0).shape == (0, 2)


def test_view_maps_parked_and_waiting_peers_but_not_moving_ones_nor_in_a_doorway():
    view = FleetView("r1", 0.275, CFG, WIDTH)
    view.update_peer(robot("r2", 7.0, 1.0, 0.0, [(9.0, 1.0)]))                   # driving
    view.update_peer(robot("r3", 2.0, 1.0, 0.0, [(1.0, 1.0)], v=0.0, active=False))   # parked
    view.update_peer(robot("r4", 7.0, 4.5, math.pi, [(2.0, 4.5)], v=0.0, waiting=True, waiting_for="r1"))
    view.update_peer(robot("r5", 5.05, 3.0, math.pi, [(2.0, 3.0)], v=0.0, waiting=True, waiting_for="r1"))
    masked = {(round(x, 2), round(y, 2)) for x, y, _ in view.mask_discs()}
    assert masked == {(7.0, 1.0), (5.05, 3.0)}
    assert view.left_spots() == []
    view.update_peer(Peer("r3", 2.5, 1.0, 0.0, 0.3, active=True, stamp=1.0, path=np.array([[3.0, 1.0]])))
    spots = view.left_spots()
    assert spots == [(2.0, 1.0, 0.275 + CFG.mask_margin)] and view.left_spots() == []


def test_view_ignores_itself_older_statuses_and_forgets_silent_peers():
    view = FleetView("r1", 0.275, CFG, WIDTH)
    view.update_peer(Peer("r1", 1.0, 1.0, 0.0))
    view.update_peer(Peer("r2", 1.0, 1.0, 0.0, stamp=5.0, seen=100.0))
    view.update_peer(Peer("r2", 9.0, 9.0, 0.0, stamp=4.0, seen=100.5))
    assert list(view.peers) == ["r2"] and view.peers["r2"].x == 1.0
    view.expire(101.0)
    assert "r2" in view.peers
    view.expire(100.0 + CFG.stale_s + 0.1)
    assert not view.peers


def test_view_is_bounded_against_a_flood_of_names():
    view = FleetView("r1", 0.275, CFG, WIDTH)
    for i in range(FleetView.MAX_PEERS + 50):
        view.update_peer(Peer(f"fake{i}", 1.0, 1.0, 0.0, seen=float(i)))
    assert len(view.peers) == FleetView.MAX_PEERS and "fake0" not in view.peers and f"fake{FleetView.MAX_PEERS + 49}" in view.peers


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="narrow_width"):
        FleetConfig(narrow_width=0.0)
    with pytest.raises(ValueError, match="outline_points"):
        FleetConfig(outline_points=2)


# -- the navigator's hook: giving way is not being stuck, and does not eat the deadline ----------


@dataclass(frozen=True)
class Avoid:
    v: float
    w: float
    active: bool
    nearest: float = math.inf
    controller: str = "dwa"
    reason: str = ""
    v_limit: float = math.inf
    ok: bool = True


def test_navigator_giving_way_is_neither_stuck_nor_late():
    cfg = NavigatorConfig(progress_time_s=5.0, timeout_factor=1.0, timeout_margin_s=5.0)
    wps = [(2.0, 0.0), (4.0, 0.0)]
    s, _ = step(nav.initial_state(), nav.MapReady(0.0), cfg)
    s, _ = step(s, nav.GoalReceived(0.5, "g1", 4.0, 0.0, None, None), cfg)
    s, _ = step(s, Tick(1.0, (0.0, 0.0, 0.0), None), cfg)
    s, _ = step(s, nav.PlanReady(1.0, "g1", np.array(wps), 4.0, "requested"), cfg)
    assert s.state is Phase.FOLLOW_PATH
    deadline = s.deadline
    wait = Avoid(0.0, 0.0, True, reason=GIVE_WAY)
    t = 1.0
    for _ in range(400):                 # 40 s of giving way: far past progress_time_s and the deadline
        t += 0.1
        s, eff = step(s, Tick(t, (0.0, 0.0, 0.0), wait), cfg)
        cmd = [e for e in eff if isinstance(e, nav.Command)]
        assert len(cmd) == 1 and cmd[0].v == 0.0 and cmd[0].w == 0.0
    assert s.state is Phase.FOLLOW_PATH and s.outcome is None and s.recovery_level == 0
    assert s.deadline == pytest.approx(deadline + 40.0)
    # standing still without the reason is being stuck: the recoveries start
    for _ in range(60):
        t += 0.1
        s, _ = step(s, Tick(t, (0.0, 0.0, 0.0), Avoid(0.0, 0.0, True)), cfg)
    assert s.recovery_level == 1


# -- the simulator: robots see each other, and a contact counts for both -------------------------


def test_robots_see_each_other_as_discs():
    w = World(np.zeros((100, 200), dtype=bool), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(3.0, 2.5, 0.0))
    w.add_robot("r2", Pose(6.0, 2.5, -math.pi / 2))
    w.add_robot("r3", Pose(3.0, 4.0, 0.0))
    s1 = w.scan("r1")
    assert s1[180] == pytest.approx(3.0 - 0.275)             # r2's disc, straight ahead
    assert s1[360] == pytest.approx(1.5 - 0.275)             # r3's, to the left (index 360 = +90 deg)
    assert w.scan("r2")[0] == pytest.approx(3.0 - 0.275)     # r2 faces -y: r1 on its right


def test_robot_robot_contact_is_a_collision_for_both():
    w = World(np.zeros((100, 200), dtype=bool), RES, (0.0, 0.0))
    w.add_robot("r1", Pose(3.0, 2.5, 0.0))
    w.add_robot("r2", Pose(4.0, 2.5, 0.0))                   # standing still, 0.45 m ahead of r1's edge
    for _ in range(60):
        w.set_command("r1", 0.5, 0.0)
        w.step(0.05)
    assert w.collisions("r1") == 1 and w.collisions("r2") == 1
    assert w.in_contact("r1") and w.in_contact("r2")
    gap = math.hypot(w.true_pose("r2").x - w.true_pose("r1").x, 0.0) - 0.55
    assert -1e-9 <= gap <= 1e-3                               # never overlapping
    for _ in range(20):                                       # r1 backs away: both released
        w.set_command("r1", -0.3, 0.0)
        w.step(0.05)
    assert not w.in_contact("r1") and not w.in_contact("r2")
    assert w.collisions("r1") == 1 and w.collisions("r2") == 1


def test_a_peer_that_parks_on_a_box_and_leaves_takes_only_its_own_cells_with_it():
    # two forged statuses on the made-up robot's own key: parked on a learned box, then gone 50 m
    # off. The mapper forgot everything within 1.15 m of the spot, the box (static) included.
    from navd import messages as m
    from navd.mapper import MapperConfig, ObjectMapper
    from navd.nodes.mapper_node import MapperNode
    om = ObjectMapper((200, 200), 0.05, (0.0, 0.0), None,
                      MapperConfig(threshold=7.0, ageing=0.14, static_threshold=10.0))
    ang = np.linspace(-0.2, 0.2, 41)
    for k in range(40):                               # a box's face at x = 4.8, seen from (2, 5)
        om.update((2.0, 5.0, 0.0), (4.8 - 2.0) / np.cos(ang), ang, 8.0, 0.1 * k)
    box = om.objects.copy()
    assert box.sum() > 5 and om.static_mask()[box].all()
    view = FleetView("r1", 0.275, CFG, None)
    node = MapperNode(None, om, fleet=view)
    sent: list[m.MapUpdate] = []
    node._pub = type("Pub", (), {"put": staticmethod(sent.append)})()
    no = (np.zeros(0), np.zeros(0))

    view.update_peer(Peer("ghost", 5.0, 5.0, 0.0, v=0.0, radius=1.0, active=False, stamp=1.0))
    node._fleet_filter((2.0, 5.0, 0.0), *no, 8.0, 1.0)
    view.update_peer(Peer("ghost", 55.0, 55.0, 0.0, v=0.5, radius=1.0, active=True, stamp=2.0,
                          path=np.array([[56.0, 55.0]])))
    node._fleet_filter((2.0, 5.0, 0.0), *no, 8.0, 1.1)
    assert np.array_equal(om.objects, box) and not any(u.removed for u in sent)
    # a robot that really stood there: the cells its body made while parked go when it leaves
    view.update_peer(Peer("r2", 5.6, 5.0, 0.0, v=0.0, radius=0.275, active=False, stamp=3.0))
    node._fleet_filter((2.0, 5.0, 0.0), *no, 8.0, 1.2)
    for k in range(20):                               # its front at x = 5.325, behind the box (no ray-cast here)
        a2 = np.array([-0.01, 0.0, 0.01])
        om.update((2.0, 5.0, 0.0), np.full(3, 5.325 - 2.0) / np.cos(a2), a2, 8.0, 2.0 + 0.1 * k)
    body = om.objects & ~box
    assert body.any()
    view.update_peer(Peer("r2", 7.0, 5.0, 0.0, v=0.3, radius=0.275, active=True, stamp=4.0,
                          path=np.array([[8.0, 5.0]])))
    node._fleet_filter((2.0, 5.0, 0.0), *no, 8.0, 3.0)
    assert not (om.objects & body).any() and np.array_equal(om.objects & box, box)
