"""Every numeric option of every command is checked (finite, sign, range) by the parser, before any device opens."""

from __future__ import annotations

import argparse
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tunnelbot.robot import cli
from tunnelbot.robot.arguments import NumberType, vector3
from tunnelbot.robot.drive import DriveController
from tunnelbot.robot.errors import RobotError


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command path, parser) for the root and every sub-command, nested ones too (``params set``)."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, (*path, name))


def _numeric_options():
    """(command path, option string or None for a positional, dest, type) of every typed argument."""
    out = []
    for path, p in _walk(cli.build_parser()):
        for a in p._actions:
            if a.type is None or isinstance(a, argparse._SubParsersAction):
                continue
            out.append((path, a.option_strings[0] if a.option_strings else None, a.dest, a.type))
    return out


PARSER = cli.build_parser()
OPTIONS = _numeric_options()
NUMBERS = [o for o in OPTIONS if isinstance(o[3], NumberType)]


def _argv(path: tuple[str, ...], option: str | None, value: str) -> list[str]:
    """A command line that sets one argument; positionals the command needs are filled with a word."""
    p = cli.build_parser()
    for name in path:
        p = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
    argv = list(path)
    if option is not None:
        argv.append(f"{option}={value}")  # one word, so "-inf" is a value and not an option
    for a in p._actions:  # required options, e.g. scan --route and --out
        if a.option_strings and a.required and a.option_strings[0] != option:
            argv += [a.option_strings[0], "x"]
    argv.append("--")  # what follows are positionals, "-inf" included
    for a in p._actions:
        if a.option_strings or isinstance(a, argparse._SubParsersAction):
            continue
        argv.append(value if option is None and a.type is not None else "x")
    return argv


def test_every_number_a_command_takes_is_a_checked_number():
    plain = [(p, o) for p, o, _, t in OPTIONS if t in (int, float)]
    assert not plain, f"options that take an unchecked float/int (use robot.arguments): {plain}"
    assert len(NUMBERS) >= 30  # drive, status, scan, demo, sim, report, reconstruct, replay, params, robot options


def _bad_values(t: NumberType) -> st.SearchStrategy[str]:
    bad = ["nan", "NaN", "inf", "-inf", "1e400", "", "abc", "9" * 5000, "0x10"]
    if t.lo is not None:
        bad += [repr(t.lo - 1), repr(-abs(t.lo) - 1e9)] + ([repr(float(t.lo))] if t.lo_open else [])
        if not t.integer:
            bad.append(repr(math.nextafter(t.lo, -math.inf)))
    if t.hi is not None:
        bad += [repr(t.hi + 1), repr(t.hi * 10 + 1e9)]
    if t.integer:
        bad += ["1.5", "2e3"]
    return st.sampled_from(bad)


@pytest.fixture
def no_devices(monkeypatch):
    """Fail the test if a command gets as far as opening the robot's link or a camera."""
    import tunnelbot.drivers.camera as camera
    import tunnelbot.drivers.serial_link as link

    def refuse(*a, **kw):
        raise AssertionError("a device was opened although an argument was bad")

    monkeypatch.setattr(link.SerialLink, "open", refuse)
    monkeypatch.setattr(camera, "open_camera", refuse)
    monkeypatch.setattr(cli, "build_parser", lambda: PARSER)  # the same parser main() builds, built once


@pytest.mark.parametrize(
    ("path", "option", "dest", "kind"), NUMBERS, ids=[f"{' '.join(p)} {o or d}" for p, o, d, _ in NUMBERS]
)
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_bad_number_is_one_line_and_exit_2_before_any_device(path, option, dest, kind, data, capsys, no_devices):
    value = data.draw(_bad_values(kind))
    with pytest.raises(SystemExit) as exc:
        cli.main(_argv(path, option, value))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    name = option or dest.upper()
    assert lines[0].startswith(f"tunnelbot {' '.join(path)}: error: argument ") and name in lines[0], lines[0]
    assert "expected" in lines[0] and "Traceback" not in err


@pytest.mark.parametrize(
    ("path", "option", "dest", "kind"), NUMBERS, ids=[f"{' '.join(p)} {o or d}" for p, o, d, _ in NUMBERS]
)
@settings(max_examples=10, deadline=None)
@given(data=st.data())
def test_a_number_in_range_is_taken_as_written(path, option, dest, kind, data):
    lo = kind.lo if kind.lo is not None else -1e6
    hi = kind.hi if kind.hi is not None else 1e6
    if kind.integer:
        v = data.draw(st.integers(math.ceil(lo), int(hi)))
        text = str(v)
    else:
        v = data.draw(st.floats(lo, hi, exclude_min=kind.lo_open, allow_nan=False))
        text = repr(v)
    assert kind(text) == v


@pytest.mark.parametrize("text", ["0,0,0", "nan,0,1", "1,2", "1,2,3,4", "a,b,c", "inf,0,0", ""])
def test_a_direction_is_three_finite_numbers_not_all_zero(text):
    with pytest.raises(argparse.ArgumentTypeError, match="three finite numbers"):
        vector3()(text)
    assert vector3()("0, 0.5 ,-1") == (0.0, 0.5, -1.0)


class _Limits:
    max_linear_speed = 0.8
    max_angular_speed = 1.5


@given(v=st.floats(allow_nan=True, allow_infinity=True), w=st.floats(allow_nan=True, allow_infinity=True))
def test_the_controller_refuses_a_non_finite_request_and_clamps_the_rest(v, w):
    ctl = DriveController(kinematics=None, limits=_Limits())
    if math.isfinite(v) and math.isfinite(w):
        ctl.request(v, w)
        rv, rw = ctl.requested
        assert abs(rv) <= 0.8 and abs(rw) <= 1.5 and (rv == v or abs(rv) == 0.8) and (rw == w or abs(rw) == 1.5)
    else:
        ctl.request(0.3, 0.1)
        with pytest.raises(RobotError, match="expected finite numbers"):
            ctl.request(v, w)
        assert ctl.requested == (0.3, 0.1)  # the last good request stands; nothing non-finite reaches the motors
