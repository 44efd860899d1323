"""The fleet node over a real zenoh pair: whose statuses it takes (a robot speaks only for itself)."""
from __future__ import annotations

import asyncio

from navd import messages as m
from navd import topics as T
from navd.bus import Bus, loopback_endpoint
from navd.fleet import FleetConfig, FleetView
from navd.nodes.fleet_node import FleetNode


def _status(robot: str, radius: float = 0.275) -> m.FleetStatus:
    return m.FleetStatus(stamp=1.0, robot=robot, x=2.0, y=2.0, theta=0.0, v=0.0, radius=radius,
                         state=m.NavStateName.STOP)


async def test_a_status_is_taken_only_from_its_own_robots_key_and_with_a_body_it_can_have():
    ep = loopback_endpoint()
    own = await Bus.open("r1", mode="peer", listen=[ep], connect=[])
    other = await Bus.open("r2", mode="peer", listen=[], connect=[ep])
    view = FleetView("r1", 0.275, FleetConfig(enabled=True))
    node = FleetNode(own, view)
    errors = own.subscribe(T.ERRORS)
    task = asyncio.create_task(node.run(asyncio.Event()))
    try:
        pub = other.publisher(T.FLEET)                 # r2's own key: navd/r2/fleet
        for _ in range(100):                           # until the sessions have met
            pub.put(_status("r2"))
            await asyncio.sleep(0.05)
            if "r2" in view.peers:
                break
        assert "r2" in view.peers
        # r2 writing as r1's neighbour "r3", and with a 5 m body that would mask and clear the map
        pub.put(_status("r3"))
        pub.put(_status("r2", radius=5.0))
        seen = []
        async with asyncio.timeout(10):
            while len(seen) < 2:
                e = await errors.next()
                if e.source == T.FLEET.name:
                    seen.append(e.detail)
        assert "r3" not in view.peers and view.peers["r2"].radius == 0.275
        assert "came on 'navd/r2/fleet'" in seen[0] and "speaks only for itself" in seen[0]
        assert "max_peer_radius" in seen[1]
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        await other.close()
        await own.close()
