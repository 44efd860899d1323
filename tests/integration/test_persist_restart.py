"""kill -9 of a daemon that learned objects: the restarted daemon has them back, and the goal it died on
ends as `aborted` without the robot moving (issue 8, item 4)."""
from __future__ import annotations

import pytest

from navd import persist as P
from tests.integration.persist_rig import kill9_round

pytestmark = pytest.mark.timeout(300)


async def test_kill9_restores_learned_objects_and_aborts_the_goal(tmp_path):
    r = await kill9_round(tmp_path)
    assert r.learned >= 15                  # (polled at >= 20; a scan or two may pass before the kill)
    assert r.fraction >= 0.95, f"{r.restored} of {r.learned} object cells back"
    st = r.state_after
    assert st.goal_id == "g-persist" and st.outcome == "aborted" and st.reason == P.ABORT_REASON, st
    assert st.state == "stop"
    assert r.aborted_error is not None and r.aborted_error.goal_id == "g-persist"
    assert r.aborted_error.detail == P.ABORT_REASON
    assert r.commands_after and all(c.v == 0.0 and c.w == 0.0 for c in r.commands_after)
    assert r.moved_m < 1e-6
