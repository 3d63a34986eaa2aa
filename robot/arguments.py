"""Checked argument types for the command line: every number a command takes is finite and in range.

Why a module of its own: a bare ``type=float`` accepts ``nan``, ``inf`` and ``-1``, and a
NaN slips through every comparison (``min(vmax, nan)`` is ``vmax``: one key press asked for
full speed). Each numeric option is declared with the range it may take, so a bad value is
refused by the parser — before any device is opened, before any motor moves — with one line
that names the option, the value and what was expected. ``tests/test_cli_arguments.py`` walks
every command's parser and fails if an option takes a plain ``float`` or ``int``.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["NumberType", "integer", "number", "vector3"]

_INT = re.compile(r"[+-]?\d+")


def _fmt(x: float) -> str:
    """A bound as a user reads it: 12000000, not 1.2e+07."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else format(x, ".6g")


@dataclass(frozen=True)
class NumberType:
    """An argparse ``type=``: parses a finite number and checks it against its range.

    ``lo``/``hi`` bound the value (``None``: unbounded on that side); ``lo_open`` makes the lower
    bound strict (``> 0`` rather than ``>= 0``). ``unit`` is only for the message.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    integer: bool = False
    unit: str = ""

    @property
    def __name__(self) -> str:  # argparse names the type in some of its own messages
        return "integer" if self.integer else "number"

    def expected(self) -> str:
        """The range in words, e.g. ``a finite number > 0 and <= 5 m/s``."""
        kind = "a whole number" if self.integer else "a finite number"
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {_fmt(self.lo)}")
        if self.hi is not None:
            parts.append(f"<= {_fmt(self.hi)}")
        unit = f" {self.unit}" if self.unit else ""
        return f"{kind} {' and '.join(parts)}{unit}".rstrip() if parts else f"{kind}{unit}"

    def __call__(self, text: str) -> float | int:
        s = text.strip()
        if self.integer:
            if len(s) > 20 or not _INT.fullmatch(s):
                raise argparse.ArgumentTypeError(f"expected {self.expected()}, found {text!r}")
            value: float | int = int(s)
        else:
            if len(s) > 40:  # a 5,000-digit number is not a setting
                raise argparse.ArgumentTypeError(f"expected {self.expected()}, found a {len(s)}-character value")
            try:
                value = float(s)
            except ValueError:
                raise argparse.ArgumentTypeError(f"expected {self.expected()}, found {text!r}") from None
            if not math.isfinite(value):
                raise argparse.ArgumentTypeError(f"expected {self.expected()}, found {text!r}")
        low_bad = self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo)
        if low_bad or (self.hi is not None and value > self.hi):
            raise argparse.ArgumentTypeError(f"expected {self.expected()}, found {text!r}")
        return value


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, unit: str = "") -> NumberType:
    """A finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    return NumberType(lo=lo, hi=hi, lo_open=lo_open, unit=unit)


def integer(lo: int | None = None, hi: int | None = None, *, unit: str = "") -> NumberType:
    """A whole number in ``[lo, hi]``."""
    return NumberType(lo=lo, hi=hi, integer=True, unit=unit)


def vector3(*, nonzero: bool = True) -> Callable[[str], tuple[float, float, float]]:
    """``x,y,z``: three finite numbers (not all zero with ``nonzero``: a direction)."""

    def parse(text: str) -> tuple[float, float, float]:
        want = "three finite numbers x,y,z" + (", not all zero" if nonzero else "")
        parts = text.split(",")
        try:
            if len(text) > 120 or len(parts) != 3:
                raise ValueError
            x, y, z = (float(p) for p in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, e.g. 0,0,1, found {text!r}") from None
        if not all(math.isfinite(c) for c in (x, y, z)) or (nonzero and x == y == z == 0.0):
            raise argparse.ArgumentTypeError(f"expected {want}, e.g. 0,0,1, found {text!r}")
        return (x, y, z)

    parse.__name__ = "vector"
    return parse
