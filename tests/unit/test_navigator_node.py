"""The navigator node's own bookkeeping, without a bus (a stand-in records what it reports)."""
from __future__ import annotations

from navd import messages as m
from navd import navigator as nav
from navd.nodes.navigator_node import MAX_DEVICES, NavigatorNode


class _Bus:
    def __init__(self) -> None:
        self.reported: list[tuple[str, str, str]] = []

    def report_error(self, source: str, kind: str, detail: str, goal_id: str | None = None) -> None:
        self.reported.append((source, kind, detail))


def test_device_faults_under_ever_new_names_stay_bounded_and_still_hold_the_robot():
    bus = _Bus()
    node = NavigatorNode(bus, nav.NavigatorConfig())      # type: ignore[arg-type]  # the stand-in
    sent: list[m.CmdVel] = []
    node._cmd = type("P", (), {"put": lambda self, c: sent.append(c)})()   # type: ignore[assignment]
    for k in range(5 * MAX_DEVICES):
        node._device(m.DeviceStatus(stamp=float(k), device=f"dev{k}", ok=False, reason="forged"))
    assert len(node._device_faults) == MAX_DEVICES
    assert node.s.fault is not None and sent and sent[-1].v == 0.0   # in fault: the robot is held
    assert sum("more than" in d for _, _, d in bus.reported) == 4 * MAX_DEVICES
    for k in range(MAX_DEVICES):                           # each real name's ok clears its own
        node._device(m.DeviceStatus(stamp=1e3 + k, device=f"dev{k}", ok=True))
    assert not node._device_faults and node.s.fault is None
