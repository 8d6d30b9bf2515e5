"""The leader's reference expressions: each allowed function with its own number of arguments."""

import numpy as np
import pytest

from agents.core.errors import ParameterError
from agents.core.reference import compile_reference


@pytest.mark.parametrize("text, problem", [
    # numpy's extra positional arguments are outputs: sin(t, t) wrote the sine into t
    ("sin(t, t)", "sin takes 1 argument, got 2"),
    ("maximum(t, 0, t)", "maximum takes 2 arguments, got 3"),
    ("clip(t)", "clip takes 3 arguments, got 1"),
    ("heaviside(t, 0)", "heaviside takes 1 argument, got 2"),  # was: <lambda>() takes 1 positional argument...
    ("0.1 * tanh()", "tanh takes 1 argument, got 0"),
    ("clip(t, a_min=0, a_max=1)", "clip takes no keyword arguments"),
])
def test_a_function_called_with_the_wrong_number_of_arguments_is_refused_in_one_line(text, problem):
    with pytest.raises(ParameterError) as exc:
        compile_reference(text)
    assert str(exc.value) == f"reference {text!r}: {problem}"


def test_each_function_with_its_own_count_evaluates():
    t = np.array([0.0, 0.5, 2.0])
    assert np.allclose(compile_reference("clip(t, 0, 1)")(t), [0.0, 0.5, 1.0])
    assert np.allclose(compile_reference("maximum(t - 1, 0)")(t), [0.0, 0.0, 1.0])
    assert np.allclose(compile_reference("heaviside(t - 1)")(t), [0.0, 0.0, 1.0])
    assert np.allclose(compile_reference("sin(t)")(t), np.sin(t))


def test_a_reference_that_overflows_on_its_way_to_a_fine_value_says_nothing():
    """(From a probing review) 0.3 + 0.1 / (1 + exp(t * t)) is fine everywhere (exp overflows to
    inf, 1 / inf is 0), but numpy's "overflow encountered in exp" came out raw on stderr and in
    every process's log; a value that is no number is the callers' to refuse (first_unfit)."""
    import warnings

    import numpy as np

    from agents.core.reference import compile_reference, first_unfit

    ref = compile_reference("0.3 + 0.1 / (1 + exp(t * t))", duration=40.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        values = ref(np.linspace(0.0, 40.0, 4001))
        assert first_unfit(values) is None and values[-1] == 0.3
        assert first_unfit(compile_reference("1 / (t - 0.5)")(np.array([0.5]))) == 0  # (inf, quietly)
