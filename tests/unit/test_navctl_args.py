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
])
def test_bad_arguments_exit_2_saying_why(capsys, argv, said):
    assert navctl.main(argv) == 2
    assert said in capsys.readouterr().err
