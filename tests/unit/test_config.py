from __future__ import annotations

import pytest

from navd import config as C
from navd.fuzzy import Avoider
from tests.conftest import ROOT


def test_shipped_configs_load_and_every_key_is_known():
    for name in ("sim.toml", "navd.toml"):
        cfg = C.load(ROOT / "configs" / name)
        assert cfg.robot.radius == 0.275 and cfg.robot.safety == 0.07
        assert cfg.bus.multicast_scouting is False
        assert all(ep.startswith(("tcp/127.0.0.1", "tcp/[::1]", "unixsock")) for ep in cfg.bus.listen) or name == "navd.toml"


def test_defaults_are_the_papers():
    cfg = C.from_dict({})
    assert cfg.robot.radius == 0.275 and cfg.robot.safety == 0.07
    assert cfg.mapper.threshold == 10 and cfg.mapper.ageing == pytest.approx(0.1)
    assert Avoider(cfg.avoider, cfg.geometry()).window == pytest.approx(0.55)
    assert cfg.bus.listen == ["tcp/127.0.0.1:7447"] and not cfg.bus.multicast_scouting


@pytest.mark.parametrize("text, key", [
    ("[planner]\nconectivity = 8\n", "planner.conectivity"),
    ("[planner]\nconnectivity = 6\n", "planner.connectivity"),
    ("[robot]\nradius = 'big'\n", "robot.radius"),
    ("[mapper]\nthreshold = -1\n", "threshold"),
    ("[avoider]\nrobot_radius = 0.3\n", "avoider.robot_radius"),
    ("[bus]\nmode = 'router2'\n", "bus.mode"),
    ("colour = 1\n", "colour"),
    ("[navigator]\ncruise_speed = 0\n", "cruise_speed"),
    ("[planner]\nsqueeze_ratio = 0.5\n", "planner.squeeze_ratio"),
    ("[planner]\nsqueeze_slack = -1\n", "planner.squeeze_slack"),
    ("[planner]\nsqueeze_age = nan\n", "planner.squeeze_age"),
    ("[planner]\nwalker_hold = -1\n", "planner.walker_hold"),
    ("[monitor]\nscan_timeout_s = 1e-6\n", "monitor.scan_timeout_s"),
    ("robot_name = \"r#1\"\n", "robot_name"),
    ("robot_name = \"r?1\"\n", "robot_name"),
    ("[controller]\nrange_max = 0.2\n", "controller.range_max"),
    ("[planner]\nwalker_hold = inf\n", "planner.walker_hold"),
])
def test_bad_keys_and_values_name_file_and_key(tmp_path, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(C.ConfigError) as e:
        C.load(f)
    assert "bad.toml" in str(e.value) and key in str(e.value)


def test_not_toml_and_missing(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("[[[")
    with pytest.raises(C.ConfigError, match="not valid TOML"):
        C.load(f)
    with pytest.raises(C.ConfigError, match="cannot read"):
        C.load(tmp_path / "none.toml")


def test_robot_radius_sets_the_avoider_window_and_toml_roundtrip(tmp_path):
    cfg = C.from_dict({"robot": {"radius": 0.3}})
    assert cfg.geometry().radius == 0.3
    assert Avoider(cfg.avoider, cfg.geometry()).window == pytest.approx(0.6)   # 2R
    f = tmp_path / "rt.toml"
    f.write_text(C.to_toml(C.to_dict(cfg)))
    assert C.load(f).robot.radius == 0.3


def _keys(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _keys(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}"


def test_every_key_is_in_the_shipped_configs():
    """configs/navd.toml and configs/sim.toml name every key (those without a value, commented)."""
    import dataclasses
    cfg = C.from_dict({"drivers": {"p2os": {}, "lms200": {}}})
    keys = set(_keys(C.to_dict(cfg))) | {"mapper.static_threshold", "mapper.max_count"}
    keys |= {"robot.laser_offset"}
    for name, skip in (("navd.toml", ()), ("sim.toml", ("drivers.",))):
        text = (ROOT / "configs" / name).read_text()
        for key in sorted(keys):
            if key.startswith(skip):
                continue
            leaf = key.rsplit(".", 1)[-1]
            assert f"\n{leaf} =" in text or f"\n# {leaf} =" in text, f"{name} lacks {key}"
    assert dataclasses.is_dataclass(cfg.mapper)


# -- issue 8: check-config validates what run validates --------------------------------------

RUN_FAILURES = [
    ("[robot]\nradius = 1e308\n", "robot.radius"),
    ("[robot]\nradius = 6.0\n", "robot.radius"),
    ("[map]\ngrow_margin = 1e308\n", "map.grow_margin"),
    ("[map]\ngrow_margin = 101.0\n", "map.grow_margin"),
    ("[bus]\nlisten = ['bogus']\n", "bus.listen"),
    ("[bus]\nlisten = []\n", "bus.listen"),
    ("[bus]\nlisten = ['tcp/127.0.0.1:99999']\n", "bus.listen"),
    ("[bus]\nconnect = ['tcp/127.0.0.1']\n", "bus.connect"),
    ("[monitor]\nstate_rate_hz = 1e308\n", "monitor.state_rate_hz"),
    ("[monitor]\nstate_rate_hz = 101.0\n", "monitor.state_rate_hz"),
    ("[monitor]\nscan_timeout_s = 1e308\n", "monitor.scan_timeout_s"),
    ("[monitor]\nscan_timeout_s = 3601.0\n", "monitor.scan_timeout_s"),
    ("[planner]\nmin_step = inf\n", "planner.min_step"),
    ("[planner]\nmin_step = nan\n", "planner.min_step"),
    ("[map]\nmax_cells = 1000000000000000000\n", "map.max_cells"),
    ("[map]\norigin = [1e308, 0.0]\n", "map.origin"),
    ("[drivers]\ninitial_pose = [0.0, nan, 0.0]\n", "drivers.initial_pose"),
    # the generic bound reaches the cores' own sections too
    ("[navigator]\ntimeout_margin_s = 1e308\n", "navigator.timeout_margin_s"),
    ("[guard]\nlatency = inf\n", "guard.latency"),
    # the drivers' own safety timers must stay timers (1e6 s: a watchdog that never trips)
    ("[drivers.p2os]\nwatchdog_s = 1e6\n", "p2os.watchdog_s"),
    ("[drivers.p2os]\nsilence_s = 1e6\n", "p2os.silence_s"),
    ("[drivers.p2os]\ntick_s = 1e6\n", "p2os.tick_s"),
    ("[drivers.lms200]\nstale_timeout_s = 1e6\n", "lms200.stale_timeout_s"),
    # an empty map keeps to map.max_cells (10 m at 1 mm: 1e8 cells, gigabytes, a MemoryError at start)
    ("[map]\nfile = \"\"\nwidth = 10.0\nheight = 10.0\nresolution = 0.001\n", "map.max_cells raises it"),
]


@pytest.mark.parametrize("text, key", RUN_FAILURES)
def test_values_that_fail_at_run_time_fail_the_load(tmp_path, text, key):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(C.ConfigError) as e:
        C.load(f)
    assert "bad.toml" in str(e.value) and key in str(e.value), str(e.value)


def test_an_empty_map_beyond_the_default_cap_is_taken_when_max_cells_allows_it(tmp_path):
    f = tmp_path / "big.toml"
    f.write_text("[map]\nfile = \"\"\nwidth = 10.0\nheight = 10.0\nresolution = 0.004\nmax_cells = 7000000\n")
    assert C.load(f).map.max_cells == 7_000_000


@pytest.mark.parametrize("text, key", [RUN_FAILURES[0], RUN_FAILURES[4], RUN_FAILURES[14]])
def test_check_config_exits_2_naming_the_key(tmp_path, capsys, text, key):
    from navd import cli
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert cli.main(["check-config", "--config", str(f)]) == 2
    assert key in capsys.readouterr().err


@pytest.mark.parametrize("ep", ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tls/robot.local:7447",
                                "udp/10.0.0.2:7447", "unixsock-stream/run/navd.sock", "tcp/0.0.0.0:0",
                                "tcp/127.0.0.1:7447#iface=lo"])
def test_valid_endpoints_pass(ep):
    assert C.endpoint_problem(ep) is None


@pytest.mark.parametrize("ep", ["bogus", "", "tcp/", "tcp/host", "tcp/host:port", "serial//dev/tty0",
                                "unixsock-stream/", "tcp/127.0.0.1:70000"])
def test_invalid_endpoints_are_named(ep):
    assert C.endpoint_problem(ep) is not None


def test_client_mode_may_have_no_listen_but_needs_connect():
    cfg = C.from_dict({"bus": {"mode": "client", "listen": [], "connect": ["tcp/127.0.0.1:7447"]}})
    assert cfg.bus.listen == []
    with pytest.raises(C.ConfigError, match="bus.connect"):
        C.from_dict({"bus": {"mode": "client", "listen": [], "connect": []}})


def test_an_empty_map_too_big_to_allocate_is_refused():
    with pytest.raises(C.ConfigError, match="map.width"):
        C.from_dict({"map": {"width": 20000.0, "height": 20000.0, "resolution": 0.001}})


# A map file's own resolution and origin: the bounds of the same [map] keys (the messages' bounds).
MAP_FILE_FAILURES = [
    ("1.0e-9", "[0.0, 0.0, 0.0]", "'resolution'"),      # would never become ready (1e22 cells)
    ("1e-09", "[0.0, 0.0, 0.0]", "'resolution'"),       # scientific notation read as a number
    ("1.0e+9", "[0.0, 0.0, 0.0]", "'resolution'"),      # nearest free points beyond the world
    ("0.05", "[1.0e+300, 0.0, 0.0]", "'origin'"),       # failure texts beyond any reason's length
    ("0.05", "[0.0, -1e5, 0.0]", "'origin'"),
    ("10", "[0.0, 0.0, 0.0]", "the map is 20010 x 1000 m"),    # in bounds, but 20 km wide
]


def _map_config(tmp_path, res, origin, width=100):
    import numpy as np
    (tmp_path / "room.pgm").write_bytes(b"P5\n%d 100\n255\n" % width + np.full((100, width), 254, np.uint8).tobytes())
    (tmp_path / "room.yaml").write_text(f"image: room.pgm\nresolution: {res}\norigin: {origin}\n")
    (tmp_path / "c.toml").write_text('[map]\nfile = "room.yaml"\n')
    return tmp_path / "c.toml"


@pytest.mark.parametrize("res, origin, what", MAP_FILE_FAILURES)
def test_a_map_files_values_outside_the_map_keys_bounds_fail_check_config(tmp_path, capsys, res, origin, what):
    from navd import app, cli
    from navd.grid import MapError
    f = _map_config(tmp_path, res, origin, width=2001 if what.startswith("the map") else 100)
    with pytest.raises(MapError) as e:
        app.load_prior(C.load(f))
    assert "room.yaml" in str(e.value) and what in str(e.value), str(e.value)
    assert cli.main(["check-config", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert "room.yaml" in err and what in err, err


def test_a_map_file_at_the_bounds_passes_check_config(tmp_path, capsys):
    from navd import cli
    f = _map_config(tmp_path, "1e-3", "[-1e4, 1e+4, 0]")
    assert cli.main(["check-config", "--config", str(f)]) == 0
    assert "map 100x100 at 0.001 m" in capsys.readouterr().out


# Every speed and turn rate the navigator commands by itself is held to [robot] v_max / w_max.
@pytest.mark.parametrize("nav, key, limit", [
    ({"recovery_backoff_speed": 5.0}, "navigator.recovery_backoff_speed", "robot.v_max = 0.75 m/s"),
    ({"recovery_backoff_speed": 0.76}, "navigator.recovery_backoff_speed", "robot.v_max = 0.75 m/s"),
    ({"cruise_speed": 5.0, "min_speed": 1.0}, "navigator.cruise_speed", "robot.v_max = 0.75 m/s"),
    ({"max_turn_rate": 5.0}, "navigator.max_turn_rate", "robot.w_max = 1.74533 rad/s"),
    ({"max_turn_rate": 5.0, "min_align_rate": 4.0}, "navigator.max_turn_rate", "robot.w_max"),
])
def test_navigator_motion_keys_are_held_to_the_robot_limits(tmp_path, capsys, nav, key, limit):
    from navd import cli
    f = tmp_path / "bad.toml"
    f.write_text(C.to_toml({"navigator": nav}))
    with pytest.raises(C.ConfigError) as e:
        C.load(f)
    assert f"key '{key}'" in str(e.value) and limit in str(e.value), str(e.value)
    assert cli.main(["check-config", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert key in err and len(err.strip().splitlines()) == 1, err


def test_navigator_motion_keys_at_the_robot_limits_pass():
    cfg = C.from_dict({"robot": {"v_max": 0.5, "w_max": 1.0},
                       "navigator": {"cruise_speed": 0.5, "recovery_backoff_speed": 0.5,
                                     "min_speed": 0.5, "max_turn_rate": 1.0, "min_align_rate": 1.0}})
    assert cfg.navigator.recovery_backoff_speed == 0.5
    # left out, the turn rate and the align floor default within w_max
    cfg = C.from_dict({"robot": {"w_max": 0.1}})
    assert cfg.navigator.max_turn_rate == 0.1 and cfg.navigator.min_align_rate <= 0.1
