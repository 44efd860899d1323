"""Every file navd is pointed at (the config, the users and password files, a map's YAML and
image, the TLS files, plan queries, a scenario) is read through navd.files: a regular file of
bounded size, else one line saying what the path is and exit 2 (never a hang on /dev/zero or a
FIFO, never a traceback)."""
from __future__ import annotations

import os

import pytest

from navd import config as C
from navd import files
from navd.grid import MapError, load_any, load_map_yaml

pytestmark = pytest.mark.timeout(30)   # before the fix, /dev/zero never ended


@pytest.fixture
def fifo(tmp_path):
    p = tmp_path / "pipe.toml"
    os.mkfifo(p)
    return p


def test_the_helper_refuses_what_is_not_a_bounded_regular_file(tmp_path, fifo):
    with pytest.raises(files.FileReadError, match="a character device, not a regular file"):
        files.read_text("/dev/zero")
    with pytest.raises(files.FileReadError, match="a directory, not a regular file"):
        files.read_text(tmp_path)
    with pytest.raises(files.FileReadError, match="a named pipe, not a regular file"):
        files.read_text(fifo)   # nobody writes it: a plain open would block for ever
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (files.MAX_TEXT_BYTES + 1))
    with pytest.raises(files.FileReadError, match=r"1048577 bytes, more than the 1 MiB allowed"):
        files.read_text(big)
    (tmp_path / "latin.toml").write_bytes(b"a = 1\n\xff\n")
    with pytest.raises(files.FileReadError, match=r"not UTF-8 text: byte 0xff at offset 6"):
        files.read_text(tmp_path / "latin.toml")
    with pytest.raises(files.FileReadError) as e:
        files.read_text(tmp_path / "none.toml")
    assert e.value.missing and "No such file" in str(e.value)
    ok = tmp_path / "ok.toml"
    ok.write_bytes(b"#" * files.MAX_TEXT_BYTES)
    assert len(files.read_text(ok)) == files.MAX_TEXT_BYTES


def _run_cli(capsys, *argv: str) -> tuple[int, str]:
    from navd import cli
    rc = cli.main(list(argv))
    return rc, capsys.readouterr().err.strip()


@pytest.mark.parametrize("cmd", ["check-config", "run"])
def test_config_that_is_a_device_or_a_fifo_exits_2_in_one_line(capsys, fifo, cmd):
    rc, err = _run_cli(capsys, cmd, "--config", "/dev/zero")
    assert rc == 2 and len(err.splitlines()) == 1
    assert "/dev/zero: cannot read config (a character device, not a regular file)" in err
    rc, err = _run_cli(capsys, cmd, "--config", str(fifo))
    assert rc == 2 and "a named pipe" in err and len(err.splitlines()) == 1


def test_users_file_on_dev_zero_is_refused_naming_the_key(tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_text('[bus.auth]\nusers_file = "/dev/zero"\n')
    with pytest.raises(C.ConfigError) as e:
        C.load(f)
    assert "bus.auth.users_file" in str(e.value) and "a character device" in str(e.value)
    (tmp_path / "users.txt").write_bytes(b"op:" + b"x" * (files.MAX_TEXT_BYTES + 1) + b"\n")
    f.write_text('[bus.auth]\nusers_file = "users.txt"\n')
    with pytest.raises(C.ConfigError, match="more than the 1 MiB allowed"):
        C.load(f)
    rc, err = _run_cli(capsys, "check-config", "--config", str(f))
    assert rc == 2 and "bus.auth.users_file" in err and len(err.splitlines()) == 1


def test_tls_files_must_be_bounded_regular_files(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[bus.tls]\nroot_ca_certificate = "/dev/zero"\n')
    with pytest.raises(C.ConfigError, match=r"bus.tls.root_ca_certificate.*a character device"):
        C.load(f)


def test_not_utf8_and_nested_too_deep_configs_are_one_line_errors(tmp_path, capsys):
    (tmp_path / "latin.toml").write_bytes(b"\xff\xfe[bus]\n")
    with pytest.raises(C.ConfigError, match=r"latin.toml: cannot read config \(not UTF-8 text: byte 0xff at offset 0\)"):
        C.load(tmp_path / "latin.toml")
    (tmp_path / "deep.toml").write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(C.ConfigError, match="deep.toml: not valid TOML .*nested too deeply"):
        C.load(tmp_path / "deep.toml")
    for name in ("latin.toml", "deep.toml"):
        rc, err = _run_cli(capsys, "check-config", "--config", str(tmp_path / name))
        assert rc == 2 and name in err and len(err.splitlines()) == 1, err


def _yaml_map(tmp_path, image: str) -> str:
    y = tmp_path / "m.yaml"
    y.write_text(f"image: {image}\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n")
    return str(y)


@pytest.mark.parametrize("image, body, said", [
    ("maxval0.pgm", b"P5\n4 4\n0\n" + b"\x00" * 16, "not a readable image (maxval must be greater than 0"),
    ("p2short.pgm", b"P2\n2 2\n255\n255 255 255\n", "not a readable image (not enough image data)"),
])
def test_bad_pgm_headers_are_map_errors(tmp_path, capsys, image, body, said):
    (tmp_path / image).write_bytes(body)
    y = _yaml_map(tmp_path, image)
    with pytest.raises(MapError, match=image) as e:
        load_any(y)
    assert said in str(e.value)
    (tmp_path / "c.toml").write_text(f'[map]\nfile = "{y}"\n')
    rc, err = _run_cli(capsys, "check-config", "--config", str(tmp_path / "c.toml"))
    assert rc == 2 and said in err and len(err.splitlines()) == 1, err


def test_map_paths_that_are_not_regular_files_say_what_they_are(tmp_path, fifo):
    (tmp_path / "dir.pgm").mkdir()
    for image, said in (("dir.pgm", "cannot read image file (a directory, not a regular file)"),
                        ("/dev/zero", "cannot read image file (a character device, not a regular file)"),
                        (str(fifo), "a named pipe, not a regular file"),
                        ("none.pgm", "image file not found")):
        with pytest.raises(MapError) as e:
            load_any(_yaml_map(tmp_path, image))
        assert said in str(e.value), str(e.value)
    with pytest.raises(MapError, match="cannot read map YAML file \\(a character device"):
        load_map_yaml("/dev/zero")
    (tmp_path / "deep.yaml").write_text("[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(MapError, match="not valid YAML \\(nested too deeply\\)"):
        load_any(tmp_path / "deep.yaml")
    (tmp_path / "d.map").mkdir()
    with pytest.raises(MapError, match="cannot read a Moving AI map \\(a directory"):
        load_any(tmp_path / "d.map")


def test_password_file_and_plan_queries_are_bounded(tmp_path, capsys):
    from navd.bus import CredentialError, client_auth
    with pytest.raises(CredentialError, match="a character device, not a regular file"):
        client_auth("op", "/dev/zero")
    (tmp_path / "pw").write_text("secret\nignored\n")
    assert client_auth("op", str(tmp_path / "pw"))["transport"]["auth"]["usrpwd"]["password"] == "secret"
    (tmp_path / "m.map").write_text("type octile\nheight 2\nwidth 2\nmap\n..\n..\n")
    rc, err = _run_cli(capsys, "plan", "--map", str(tmp_path / "m.map"), "--queries", "/dev/zero")
    assert rc == 2 and "cannot read queries (a character device" in err


def test_scenario_file_is_bounded(tmp_path):
    from services.sim.scenario import ScenarioError, load_scenario
    with pytest.raises(ScenarioError, match="a character device"):
        load_scenario("/dev/zero")


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "1e308"])
def test_lms200_resolution_that_is_not_a_number_of_degrees_is_a_config_error(tmp_path, capsys, value):
    f = tmp_path / "c.toml"
    f.write_text(f"[drivers]\nenabled = true\n[drivers.lms200]\nresolution_deg = {value}\n")
    with pytest.raises(C.ConfigError, match="lms200.angle_range_deg and resolution_deg"):
        C.load(f)
    rc, err = _run_cli(capsys, "check-config", "--config", str(f))
    assert rc == 2 and "resolution_deg" in err and len(err.splitlines()) == 1, err


def test_mapper_ageing_beyond_any_count_is_a_config_error():
    with pytest.raises(C.ConfigError, match="ageing must be 0 or in"):
        C.from_dict({"mapper": {"ageing": 1e308}})
