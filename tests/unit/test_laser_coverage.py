"""navd.laser.coverage_problem: a scan the robot can be driven on looks where it goes."""
from __future__ import annotations

import math

import pytest

from navd.laser import MAX_SCAN_STEP, coverage_problem

DEG = math.pi / 180
WIDE = 90 * DEG


@pytest.mark.parametrize("angle_min, inc, n", [
    (-90 * DEG, 1 * DEG, 181),          # the LMS200's 180 deg at 1 deg
    (-90 * DEG, 0.5 * DEG, 361),
    (90 * DEG, -0.5 * DEG, 361),        # the same fan sent right to left
    (-math.pi, 2 * math.pi / 720, 720),  # a 360 deg laser
    (-45 * DEG, 1 * DEG, 91),           # exactly the cone asked for
])
def test_a_laser_that_looks_ahead_wide_enough_is_driven_on(angle_min, inc, n):
    assert coverage_problem(angle_min, inc, n, WIDE) is None


@pytest.mark.parametrize("angle_min, inc, n, words", [
    (0.0, 0.0, 1, "1 readings"),                 # one reading: no field of view
    (-1.5, 0.0, 361, "0 rad apart"),             # every reading at one bearing
    (-1.5, 1e-9, 361, "the scan looks from"),    # a sliver
    (-30 * DEG, 1 * DEG, 61, "-45 to +45"),      # 60 deg ahead: narrower than asked
    (10 * DEG, 1 * DEG, 171, "-45 to +45"),      # wide, but beside the way
    (-90 * DEG, 10 * DEG, 19, "rad apart"),      # 180 deg in 19 beams: posts fall between
])
def test_a_scan_blind_where_the_robot_goes_is_refused_with_why(angle_min, inc, n, words):
    why = coverage_problem(angle_min, inc, n, WIDE)
    assert why is not None and words in why


def test_a_zero_cone_checks_only_the_spacing():
    assert coverage_problem(-30 * DEG, 1 * DEG, 61, 0.0) is None
    assert coverage_problem(0.0, 0.0, 1, 0.0) is None
    assert coverage_problem(0.0, 0.0, 5, 0.0) is not None
    assert coverage_problem(0.0, 2 * MAX_SCAN_STEP, 5, 0.0) is not None
