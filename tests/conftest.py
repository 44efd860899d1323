"""Shared test helpers: where the external data lives, and free loopback ports."""
from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


def data_path(*parts: str) -> Path:
    p = DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"../shared/data/{'/'.join(parts)} not present")
    return p


def free_port() -> int:
    from navd.bus import loopback_endpoint
    return int(loopback_endpoint().rsplit(":", 1)[1])


def pytest_collection_modifyitems(config, items):
    """Every integration test is `slow` (real processes, zenoh sessions, pty devices): `make
    test-fast` runs the rest (`-m "not slow"`). Scenario modules mark themselves `scenario`."""
    for item in items:
        if "integration" in item.path.parts:
            item.add_marker(pytest.mark.slow)
