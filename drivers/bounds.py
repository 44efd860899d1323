"""The check both drivers' config structs make of their times: pure, no I/O."""

from __future__ import annotations

import math


def check_times(section: str, cfg: object, limits: dict[str, tuple[float, str]]) -> None:
    """Each named time of `cfg` must be a positive, finite number of seconds, at most its limit
    (a driver's own safety timers must stay timers: a watchdog of 1e6 s is none). `limits` maps a
    field to (most, what a larger value would do). Raises ValueError naming ``section.field``."""
    for name, (most, why) in limits.items():
        value = getattr(cfg, name)
        if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
            raise ValueError(f"{section}.{name} must be a positive number of seconds, got {value!r}")
        if value > most:
            raise ValueError(f"{section}.{name} = {value!r} s is more than {most:g} s: {why}")
