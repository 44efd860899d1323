"""navctl refuses what it cannot act on before it opens a session: exit 2 and a line saying why."""
from __future__ import annotations

import pytest

from navd import navctl


@pytest.mark.parametrize("argv,said", [
    (["goal", "1", "2", "--wait", "--timeout", "nan"], "--timeout: a number of seconds"),
    (["goal", "1", "2", "--wait", "--timeout", "-1"], "--timeout: a number of seconds"),
    (["status", "--timeout", "inf"], "--timeout: a number of seconds"),
    (["--connect-timeout", "0", "status"], "--connect-timeout: a number of seconds"),
    (["--robot", "r#1", "status"], "a robot's name is letters, digits"),
    (["--robot", "", "status"], "a robot's name is a non-empty name"),
    (["status", "--robot", "r*"], "not '*'"),
    (["goal", "nan", "2"], "argument x: a number of metres in [-10000, 10000], got 'nan'"),
    (["goal", "1", "1e308"], "argument y: a number of metres"),
    (["goal", "1", "two"], "argument y: not a number of metres: 'two'"),
    (["goal", "1", "2", "--theta", "inf"], "--theta: a finite number, got 'inf'"),
    # fleet redrew in a busy loop with --period 0 (nan, -1)
    (["fleet", "--period", "0"], "--period: a number of seconds in [0.1, 1e6], got '0'"),
    (["fleet", "--period", "nan"], "--period: a number of seconds in [0.1, 1e6], got 'nan'"),
    (["fleet", "--period", "-1"], "--period: a number of seconds in [0.1, 1e6], got '-1'"),
    (["fleet", "--period", "0.01"], "--period: a number of seconds in [0.1, 1e6]"),
    (["fleet", "--period", "soon"], "--period: not a number of seconds: 'soon'"),
    (["replay", "x.mcap", "--speed", "nan"], "--speed: a number in [0, 1e6]"),
    (["replay", "x.mcap", "--speed", "-1"], "--speed: a number in [0, 1e6]"),
    (["replay", "x.mcap", "--start", "nan"], "--start: a number of seconds in [0, 1e9]"),
    (["replay", "x.mcap", "--end", "-5"], "--end: a number of seconds in [0, 1e9]"),
])
def test_bad_arguments_exit_2_saying_why(capsys, argv, said):
    assert navctl.main(argv) == 2
    assert said in capsys.readouterr().err


def test_text_from_the_network_cannot_drive_the_operators_terminal(capsys):
    """A goal id, reason or device name holding terminal escapes (a cursor move, a title change, a
    right-to-left override) is printed as visible \\xNN / \\uNNNN, never obeyed."""
    from navd import messages as m
    from navd.navctl import _fmt_result, _say
    r = m.GoalResult(stamp=1.0, goal_id="g\x1b[2J\x1b]0;pwned\x07", outcome=m.GoalOutcome.REFUSED,
                     reason="inside \u202eslaw a\r\nfake line")
    _say(_fmt_result(r))
    out = capsys.readouterr().out
    assert out == "goal g\\x1b[2J\\x1b]0;pwned\\x07: refused (inside \\u202eslaw a\\x0d\\x0afake line)\n"
    assert "\x1b" not in out and "\u202e" not in out and "\r" not in out
