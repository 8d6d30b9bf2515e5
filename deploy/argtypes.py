"""argparse types for the numbers the commands take: a bad value is refused by argparse (usage
and one error line naming the option, exit 2) instead of failing deep inside a run."""

from __future__ import annotations

import argparse
import math


def _number(text: str, *, strict: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and (value > 0 if strict else value >= 0)):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number {'>' if strict else '>='} 0")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, steps, rates, speeds)."""
    return _number(text, strict=True)


def non_negative_float(text: str) -> float:
    """A finite number >= 0 (a fault's duration, 0 meaning until undone)."""
    return _number(text, strict=False)


def non_negative_int(text: str) -> int:
    """An integer >= 0 (seeds)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text} is not >= 0")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (batch sizes, counts)."""
    value = non_negative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} is not >= 1")
    return value
