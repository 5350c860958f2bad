"""The stack checks of sim/checks.py give, item by item, what the scalar checker gives: the
same checked matrix (to the bit) or the same message."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from footlab.sim.checks import (
    FootlabError,
    check_matrix,
    check_matrix_stack,
    check_positive,
    check_positive_stack,
    check_weight,
    check_weight_stack,
    check_weights,
)

# Entries that exercise every branch: ordinary, tiny, huge, zero, negative, non-finite.
ENTRY = st.one_of(
    st.floats(-10, 10),
    st.sampled_from([0.0, 1.0, -1.0, 1e-300, 5e-324, 1e300, -1e300, 1.7e308, np.nan, np.inf, -np.inf]),
)


def scalar(f, *args, **kw):
    """(matrix, None) or (None, message) of one scalar check."""
    try:
        return f(*args, **kw), None
    except FootlabError as e:
        return None, str(e)


@st.composite
def stacks(draw, n: int):
    """A stack of n x n matrices, most of them symmetric (some definite), some not."""
    N = draw(st.integers(0, 12))
    items = []
    for _ in range(N):
        kind = draw(st.sampled_from(["any", "sym", "psd", "diag"]))
        if kind == "diag":
            m = np.diag(draw(st.lists(ENTRY, min_size=n, max_size=n)))
        else:
            m = np.array(draw(st.lists(st.lists(ENTRY, min_size=n, max_size=n), min_size=n, max_size=n)))
            if kind == "sym":
                m = np.triu(m) + np.triu(m, 1).T
            elif kind == "psd":
                with np.errstate(all="ignore"):
                    m = m @ m.T
        items.append(m)
    return np.array(items, dtype=float).reshape(N, n, n)


def assert_agree(stack_out, stack_errors, scalars):
    for k, ((want, message), got_error) in enumerate(zip(scalars, stack_errors, strict=True)):
        assert got_error == message, f"item {k}: stack says {got_error!r}, scalar says {message!r}"
        if message is None:
            np.testing.assert_array_equal(stack_out[k], want, err_msg=f"item {k}")


@settings(max_examples=150, deadline=None)
@given(stacks(3), st.sampled_from([{}, {"symmetric": True}, {"psd": True}, {"pd": True}]))
def test_matrix_stack_agrees_with_check_matrix(m, flags):
    out, errors = check_matrix_stack("Q", m, **flags)
    assert_agree(out, errors, [scalar(check_matrix, "Q", x, (3, 3), **flags) for x in m])


@settings(max_examples=150, deadline=None)
@given(stacks(4), st.booleans())
def test_weight_stack_of_matrices_agrees_with_check_weight(m, pd):
    out, errors = check_weight_stack("R", m, 4, diagonal=False, pd=pd, context="for case 'x'")
    assert_agree(out, errors, [scalar(check_weight, "R", x, 4, pd=pd, context="for case 'x'") for x in m])


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(ENTRY, min_size=4, max_size=4), max_size=12), st.booleans())
def test_weight_stack_of_diagonals_agrees_with_check_weight(d, pd):
    d = np.array(d, dtype=float).reshape(len(d), 4)
    out, errors = check_weight_stack("Q", d, 4, diagonal=True, pd=pd)
    assert_agree(out, errors, [scalar(check_weight, "Q", x, 4, pd=pd) for x in d])


WEIGHT = st.one_of(
    st.none(),
    st.lists(ENTRY, min_size=3, max_size=3),
    st.lists(st.lists(ENTRY, min_size=3, max_size=3), min_size=3, max_size=3),
    st.lists(ENTRY, min_size=1, max_size=5),  # wrong lengths
    st.lists(st.lists(ENTRY, min_size=2, max_size=2), min_size=3, max_size=3),  # wrong shapes
    st.just([[1.0, 2.0], [3.0]]),  # ragged
    st.just("eye"),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(WEIGHT, max_size=10), st.booleans())
def test_weights_as_given_agree_with_check_weight(values, pd):
    ctx = "for case 'sum' (states theta, theta_dot, a_sum)"
    out, errors = check_weights("Q", values, 3, pd=pd, context=ctx)
    assert_agree(out, errors, [scalar(check_weight, "Q", v, 3, pd=pd, context=ctx) for v in values])


def test_a_stack_of_the_wrong_item_shape_says_what_each_item_would():
    for value, diagonal in ((np.ones((5, 3)), True), (np.ones((5, 3, 3)), False)):
        with pytest.raises(FootlabError) as stack:
            check_weight_stack("Q", value, 4, diagonal=diagonal, context="for case 'coupled'")
        with pytest.raises(FootlabError) as one:
            check_weight("Q", value[0], 4, context="for case 'coupled'")
        assert str(stack.value) == str(one.value)


@settings(max_examples=100, deadline=None)
@given(st.lists(ENTRY, max_size=20))
def test_positive_stack_agrees_with_check_positive(values):
    errors = check_positive_stack("inertia", np.array(values, dtype=float), "kg m^2")
    for v, e in zip(values, errors, strict=True):
        assert e == scalar(check_positive, "inertia", v, "kg m^2")[1]


def test_messages_are_the_scalar_checkers_on_known_cases():
    # Written out, so that a change to both checkers at once still shows here.
    m = np.array([np.eye(2), [[1, 2], [0, 1]], [[np.nan, 0], [0, 1]], [[-1, 0], [0, 1]]], dtype=float)
    _, errors = check_matrix_stack("Q", m, psd=True)
    assert errors == [
        None,
        "Q must be symmetric; Q[0][1] = 2 but Q[1][0] = 0",
        "Q must be finite; Q[0][0] = nan",
        "Q must be positive semidefinite; its smallest eigenvalue is -1",
    ]


@pytest.mark.parametrize("pd", [False, True])
def test_diagonals_over_every_decade_agree_with_check_weight(pd):
    # The stack takes the smallest entry of a diagonal for its smallest eigenvalue, except
    # where LAPACK rescales: the decisions and messages must still be the scalar checker's.
    rng = np.random.default_rng(5)
    d = rng.choice([-1.0, 1.0], (3000, 3)) * 10.0 ** rng.uniform(-320, 308, (3000, 3))
    d[rng.random((3000, 3)) < 0.1] = 0.0
    d[:1000] = 10.0 ** rng.uniform(-12, 12, (1000, 3))  # a third positive definite
    out, errors = check_weight_stack("Q", d, 3, diagonal=True, pd=pd)
    assert_agree(out, errors, [scalar(check_weight, "Q", x, 3, pd=pd) for x in d])
    assert sum(e is None for e in errors) > 100 and sum(e is not None for e in errors) > 100
