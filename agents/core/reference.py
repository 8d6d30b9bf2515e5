"""The leader's reference inputs v_L(t), w_L(t), written as small expressions of t.

Scenario files give them as strings such as ``"0.6 * tanh(t)"`` or ``"0.5 * sin(pi * t / 4)"``
(section V-A-1). Expressions are parsed with :mod:`ast` and only arithmetic, the names ``t``,
``pi``, ``e`` and a fixed set of numpy functions are allowed, so a scenario file cannot run code.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from agents.core.errors import ParameterError

_FUNCTIONS: dict[str, Callable[..., object]] = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "tanh": np.tanh, "exp": np.exp,
    "sqrt": np.sqrt, "abs": np.abs, "sign": np.sign, "arctan": np.arctan,
    "minimum": np.minimum, "maximum": np.maximum, "clip": np.clip,
    "heaviside": lambda x: np.heaviside(x, 1.0),
}
# How many arguments each function takes: numpy's extra positional ones are outputs (sin(t, t)
# writes into t) or options, and a wrong count failed with numpy's or a lambda's own words.
_ARITY = {name: 1 for name in _FUNCTIONS} | {"minimum": 2, "maximum": 2, "clip": 3}
_CONSTANTS = {"pi": np.pi, "e": np.e}
_NODES = (
    ast.Expression, ast.BinOp, ast.UnaryOp, ast.Call, ast.Name, ast.Load, ast.Constant,
    ast.Add, ast.Sub, ast.Mult, ast.Div, ast.Pow, ast.Mod, ast.USub, ast.UAdd,
)

Reference = Callable[[npt.ArrayLike], npt.NDArray[np.float64]]


MAX_LENGTH = 1000  # characters of an expression
SHOWN_CHARS = 60  # of them an error message quotes


REFERENCE_LIMIT = 1e3  # |v_L|, |w_L| beyond this cannot go on the wire (agents.wire.Rate)
PROBE_STEP_S = 1e-3  # the reference is checked on this grid over the scenario's duration,
PROBE_POINTS_MAX = 200_001  # or on this many points for a very long one (a coarser grid)


def is_fit(value: float) -> bool:
    """Whether one value is one a reference may take (:func:`first_unfit` for a single float,
    without numpy's per-call cost: the leader checks two a tick)."""
    return math.isfinite(value) and abs(value) <= REFERENCE_LIMIT


def first_unfit(values: npt.ArrayLike) -> int | None:
    """Index of the first value a reference may not take (not finite, or beyond
    +-REFERENCE_LIMIT: it could not go on the wire), or None when all are fit."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    bad = ~(np.isfinite(values) & (np.abs(values) <= REFERENCE_LIMIT))
    return int(np.argmax(bad)) if bad.any() else None


def probe_grid(duration: float) -> npt.NDArray[np.float64]:
    """The times a reference is checked at over [0, duration]: a PROBE_STEP_S grid, or
    PROBE_POINTS_MAX points for a very long run."""
    return np.linspace(0.0, duration, min(int(round(duration / PROBE_STEP_S)) + 1, PROBE_POINTS_MAX))


def compile_reference(text: str, *, duration: float | None = None) -> Reference:
    """Compile an expression of t into a vectorised function t -> value.

    Args:
        text: the expression.
        duration: if given, the reference must be finite and within +-REFERENCE_LIMIT on a 1 ms
            grid of [0, duration] (at most PROBE_POINTS_MAX points); a singular expression such as
            1/(t - 0.5) is refused.

    Raises:
        ParameterError: the text is not a valid expression of the allowed form.
    """
    shown = repr(text) if len(text) <= SHOWN_CHARS else repr(text[:SHOWN_CHARS]) + "..."  # (in messages: one line)
    if len(text) > MAX_LENGTH:
        raise ParameterError(f"reference of {len(text)} characters: at most {MAX_LENGTH}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ParameterError(f"reference {shown} is not an expression: {exc.msg}") from None
    except (MemoryError, RecursionError):  # nested too deeply for the parser
        raise ParameterError(f"reference {shown}: nested too deeply") from None
    for node in ast.walk(tree):
        if not isinstance(node, _NODES):
            raise ParameterError(f"reference {shown}: {type(node).__name__} is not allowed")
        if isinstance(node, ast.Name) and node.id not in _FUNCTIONS and node.id not in _CONSTANTS and node.id != "t":
            raise ParameterError(f"reference {shown}: unknown name {node.id!r}")
        if isinstance(node, ast.Call) and not (isinstance(node.func, ast.Name) and node.func.id in _FUNCTIONS):
            raise ParameterError(f"reference {shown}: only {', '.join(sorted(_FUNCTIONS))} may be called")
        if isinstance(node, ast.Call) and node.keywords:
            raise ParameterError(f"reference {shown}: {node.func.id} takes no keyword arguments")
        if isinstance(node, ast.Call) and len(node.args) != (arity := _ARITY[node.func.id]):
            raise ParameterError(f"reference {shown}: {node.func.id} takes {arity} argument{'s' if arity > 1 else ''}, "
                                 f"got {len(node.args)}")
        if isinstance(node, ast.Constant) and (not isinstance(node.value, (int, float)) or isinstance(node.value, bool)):
            raise ParameterError(f"reference {shown}: constant {node.value!r} is not a number")
    for node in ast.walk(tree):  # (iterative: a long sum is a deep tree)
        if isinstance(node, ast.Constant) and type(node.value) is int:
            try:
                node.value = float(node.value)
            except OverflowError:
                raise ParameterError(f"reference {shown}: a constant is too large for a float") from None
    try:
        code = compile(tree, "<reference>", "eval")
    except (RecursionError, MemoryError):
        raise ParameterError(f"reference {shown}: nested too deeply") from None
    namespace = {"__builtins__": {}, **_FUNCTIONS, **_CONSTANTS}

    def reference(t: npt.ArrayLike) -> npt.NDArray[np.float64]:
        t_arr = np.asarray(t, dtype=np.float64)
        # (quiet: a value that is no number is the caller's to refuse, by first_unfit or is_fit;
        # numpy's RuntimeWarning was a raw line on stderr and in every process's log, also for
        # a reference that is fine, 1 / (1 + exp(t * t)) once exp overflows to inf)
        with np.errstate(all="ignore"):
            value = np.asarray(eval(code, namespace, {"t": t_arr}), dtype=np.float64)  # noqa: S307 - AST checked above
        if value.shape == t_arr.shape:  # (a constant gives a 0-d value for any t: broadcast below)
            return value.copy()  # a fresh array, the same numbers; broadcast_to costs ~6 us a call
        return np.broadcast_to(value, t_arr.shape).copy()

    probe_t = np.array([0.0, 1.0])
    try:
        probe = reference(probe_t)
    except OverflowError:
        raise ParameterError(f"reference {shown} overflows a float") from None
    except Exception as exc:  # noqa: BLE001 - any failure of a user expression is reported
        raise ParameterError(f"reference {shown} cannot be evaluated: {exc}") from None
    if not np.all(np.isfinite(probe)):
        k = int(np.argmax(~np.isfinite(probe)))
        raise ParameterError(f"reference {shown} is {probe[k]:.6g} at t = {probe_t[k]:.3f} s (it must stay finite)")
    if duration is not None:
        grid = probe_grid(duration)
        values = reference(grid)
        if (k := first_unfit(values)) is not None:
            raise ParameterError(f"reference {shown} is {values[k]:.6g} at t = {grid[k]:.3f} s "
                                 f"(it must stay finite and within +-{REFERENCE_LIMIT:g} over the run)")
    return reference
