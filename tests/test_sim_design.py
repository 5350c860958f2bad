"""Gain design of every case: Eq. 9, Eq. 5's structure, closed forms and equivalences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from footlab.sim import CASES, BalanceParams, DesignError, FootlabError, design, design_batch
from footlab.sim.design import K_ROBOT, from_gains, weight_shapes


def test_eq9_to_the_printed_digits():
    K = design("coupled").K
    printed = np.array([[468, 185, 0.001, -0.998], [468, 185, -0.998, 0.001]])
    np.testing.assert_array_equal(np.round(K[:, :2]), printed[:, :2])
    np.testing.assert_array_equal(np.round(K[:, 2:], 3), printed[:, 2:])


def test_coupled_structure_is_eq5_and_cross_coupled():
    s = design("coupled").structure
    assert s.symmetric and s.stable
    assert s.I2 < 0 < s.I1, "Sec. II: the cross term I2 is negative"
    assert s.cross_coupling > 100, f"|I2|/|I1| = {s.cross_coupling:.0f}: not |I1| << |I2|"
    assert s.stability_margin == pytest.approx(s.spectral_radius) and s.stability_margin < 1


def test_common_gains_of_each_case_have_the_documented_form():
    k1 = design("sum")
    P, D, I = k1.native_K[0]
    np.testing.assert_allclose(k1.K, np.tile([P / 2, D / 2, I / 2, I / 2], (2, 1)))
    k2 = design("difference")
    np.testing.assert_allclose(k2.K[:, 2], -k2.K[:, 3])
    k3 = design("independent")
    P, D, I = k3.native_K[0]
    np.testing.assert_allclose(k3.K, [[P, D, I, 0], [P, D, 0, I]])
    np.testing.assert_array_equal(design("robot").K, K_ROBOT)


def test_hidden_integrator_modes_do_not_count_against_stability():
    # case 1 never sees a_left - a_right, case 2 never sees a_left + a_right: both at z = 1
    for case, v in (("sum", [0, 0, 1, -1]), ("difference", [0, 0, 1, 1])):
        s = design(case).structure
        assert s.stable and s.spectral_radius == pytest.approx(1.0, abs=1e-12)
        assert s.hidden.sum() == 1 and s.poles[s.hidden][0] == pytest.approx(1.0)
        assert np.allclose(design(case).K @ v, 0), f"{case}: the hidden mode reaches the torques"
    s3 = design("independent").structure
    assert not s3.stable and s3.stability_margin > 1, "case 3's torque difference must diverge"


def test_difference_integral_gain_matches_the_scalar_closed_form():
    # In (v, w) = (u1 + u2, u1 - u2) the a_diff part is a scalar integrator, b = ts, with
    # R_w = 1/2: p = (q + sqrt(q^2 + 4 q r / b^2)) / 2, k_w = b p / (r + b^2 p); u1 = (v + w)/2.
    ts, q, r = 0.001, 1.0, 0.5
    p = (q + np.sqrt(q * q + 4 * q * r / ts**2)) / 2
    k_w = ts * p / (r + ts**2 * p)
    assert design("difference").native_K[0, 2] == pytest.approx(k_w / 2, rel=1e-10)


def test_alternate_formulation_is_coupled_in_sum_difference_coordinates():
    # z = T x with T = [[1,1],[1,-1]] on the integrators, so Q_z = I is Q_x = T'T = diag(1,1,2,2)
    alt = design("alternate")
    np.testing.assert_allclose(alt.K, design("coupled", Q=[1, 1, 2, 2]).K, rtol=1e-9)
    Kn = alt.native_K
    assert Kn[0, 2] == pytest.approx(Kn[1, 2]) and Kn[0, 3] == pytest.approx(-Kn[1, 3]), "Eq. 13's form"
    # its difference gain is case 2's; its sum gains are case 1's designed with R = 1/2
    assert Kn[0, 3] == pytest.approx(design("difference").native_K[0, 2], rel=1e-9)
    np.testing.assert_allclose(Kn[0, :3], design("sum", R=[[0.5]]).native_K[0] / 2, rtol=1e-9)


def test_independent_is_the_single_foot_design_of_half_the_body():
    p = BalanceParams()
    half = design("coupled", BalanceParams(ml=p.ml / 2, inertia=p.inertia / 2), feet=1)
    np.testing.assert_allclose(design("independent").native_K, half.native_K, rtol=1e-12)
    np.testing.assert_allclose(design("coupled", feet=1).native_K, design("sum").native_K, rtol=1e-12)


def test_three_collinear_feet_couple_all_integrators():
    d = design("coupled", feet=3)
    assert d.K.shape == (3, 5) and d.structure.symmetric and d.structure.stable
    integ = d.K[:, 2:]
    assert np.all(integ[~np.eye(3, dtype=bool)] < 0) and abs(d.structure.I2) > abs(d.structure.I1)
    s3 = design("sum", feet=3)
    assert np.allclose(s3.K, s3.K[0]) and np.allclose(s3.K[0, 2:], s3.native_K[0, 2] / 3)


@settings(max_examples=40, deadline=None)
@given(
    ml=st.floats(5, 100),
    ratio=st.floats(1.05, 3.0),
    ts=st.floats(2e-4, 2e-2),
    q=st.tuples(*(st.floats(1e-2, 1e2),) * 3),
    r=st.floats(1e-2, 1e2),
)
def test_symmetric_weights_give_eq5_symmetry(ml, ratio, ts, q, r):
    p = BalanceParams(ml=ml, inertia=ml * ratio, ts=ts)
    K = design("coupled", p, Q=[q[0], q[1], q[2], q[2]], R=[r, r]).K
    np.testing.assert_allclose(K[0, :2], K[1, :2], rtol=1e-9)
    # I1 can be 1e6 times smaller than P (ts = 0.2 ms): float64 resolves it only to ~1e-12 |K|
    np.testing.assert_allclose(K[0, 2:], K[1, 3:1:-1], rtol=1e-8, atol=1e-10 * np.abs(K).max())


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"Q": np.eye(2)}, r"Incompatible dimensions of Q matrix; expected \(4, 4\) for case 'coupled'"),
        (
            {"case": "sum", "Q": np.eye(4)},
            r"expected \(3, 3\) for case 'sum' \(states theta, theta_dot, a_sum\)",
        ),
        (
            {"Q": [[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
            r"Q must be symmetric; Q\[0\]\[1\] = 2",
        ),
        ({"Q": [1, 1, -1, 1]}, "Q must be positive semidefinite; its smallest eigenvalue is -1"),
        ({"R": [[1, 0], [0, 0]]}, "R must be positive definite; its smallest eigenvalue is 0"),
        ({"R": [[np.nan, 0], [0, 1]]}, r"R must be finite; R\[0\]\[0\] = nan"),
        ({"Q": [[1, 1], [1]]}, "Q must be a matrix of numbers"),
        ({"case": "zigzag"}, "unknown case 'zigzag'"),
        ({"case": "difference", "feet": 3}, "case 'difference' is defined for 2 feet only"),
        ({"feet": 0}, "feet must be an integer from 1 to 8"),
        ({"case": "robot", "Q": np.eye(4)}, "case 'robot' uses the fixed gains of Eq. 10"),
        ({"params": {"ts": -1}}, "ts must be finite and > 0 s"),
        ({"params": {"mass_kg": 3}}, "unexpected keyword argument 'mass_kg'"),
    ],
)
def test_bad_input_names_the_problem(kwargs, message):
    with pytest.raises(FootlabError, match=message):
        design(**kwargs)


def test_undetectable_weights_are_refused_with_a_reason():
    with pytest.raises(DesignError, match=r"case 'coupled': \(A, Q\) is not detectable.*a_left"):
        design("coupled", Q=[1, 1, 0, 0])


def test_batch_keeps_order_and_isolates_errors():
    reqs = [{"case": c} for c in CASES] + [{"case": "sum", "Q": np.eye(4)}, {"case": "coupled", "feet": 3}]
    out = design_batch(reqs)
    assert [type(o).__name__ for o in out] == ["Design"] * len(CASES) + ["FootlabError", "Design"]
    assert [o.case for o in out if not isinstance(o, Exception)] == [*CASES, "coupled"]
    np.testing.assert_array_equal(out[list(CASES).index("coupled")].K, design().K)


def test_weight_shapes_and_custom_gains():
    assert weight_shapes("sum") == (3, 1) and weight_shapes("difference") == (3, 2)
    assert weight_shapes("coupled", 3) == (5, 3)
    d = from_gains(K_ROBOT)
    assert d.case == "custom" and not d.structure.stable  # Eq. 10 on the nominal model: see README
    with pytest.raises(FootlabError, match=r"expected \(2, 4\)"):
        from_gains(np.eye(2))


def test_a_batch_analyses_each_design_as_it_would_alone():
    # design_batch analyses a group in one call; item i must not depend on the others
    # (hidden integrator modes of cases 1 and 2 included).
    reqs = [{"case": c, "Q": q} for c, q in [("sum", [1, 2, 3]), ("sum", [5, 1, 1]), ("difference", None)]]
    reqs += [{"case": "coupled", "Q": [1, 1, 10**k, 1]} for k in (-2, 0, 2)]
    for together, req in zip(design_batch(reqs), reqs, strict=True):
        (alone,) = design_batch([req])
        s, t = alone.structure, together.structure
        assert (s.P, s.D, s.I1, s.I2, s.symmetric, s.stability_margin) == (
            t.P,
            t.D,
            t.I1,
            t.I2,
            t.symmetric,
            t.stability_margin,
        ), req
        np.testing.assert_array_equal(s.poles, t.poles)
        np.testing.assert_array_equal(s.hidden, t.hidden)
    assert design_batch(reqs[:2])[0].structure.hidden.sum() == 1  # case 1's a_left - a_right


EXTREME = st.one_of(
    st.floats(min_value=5e-324, max_value=1.7e308, allow_nan=False, allow_infinity=False),
    st.sampled_from([5e-324, 1e-310, 1e-300, 1e-150, 1e-12, 1e12, 1e150, 1e300, 1.7e308]),
)


@settings(max_examples=200, deadline=None)
@given(
    case=st.sampled_from(["coupled", "sum", "difference", "independent", "alternate"]),
    params=st.dictionaries(st.sampled_from(["ml", "inertia", "g", "ts"]), EXTREME, max_size=4),
    q=st.lists(EXTREME | st.just(0.0), min_size=4, max_size=4),
    r=st.lists(EXTREME, min_size=2, max_size=2),
)
def test_extreme_inputs_raise_only_footlab_errors(case, params, q, r):
    # Issue 14: inertia = 1e-310 raised numpy's LinAlgError. Whatever the floats, a design
    # is answered or refused with a FootlabError, never anything else, and an answer is
    # a finite gain.
    n, m = weight_shapes(case)
    try:
        d = design(case, BalanceParams(**params) if params.get("ts", 0) <= 0.1 else None, Q=q[:n], R=r[:m])
    except FootlabError:
        return
    assert np.isfinite(d.K).all(), d.K


def test_a_plant_that_overflows_is_refused_with_a_reason():
    with pytest.raises(DesignError, match="not finite in double precision"):
        design(params=BalanceParams(inertia=1e-310))


@settings(max_examples=100, deadline=None)
@given(
    K=st.lists(
        st.lists(st.floats(-1.7e308, 1.7e308, allow_nan=False), min_size=4, max_size=4),
        min_size=2,
        max_size=2,
    ),
    params=st.dictionaries(st.sampled_from(["ml", "inertia", "g"]), EXTREME, max_size=3),
)
def test_extreme_custom_gains_are_analysed_or_refused_with_footlab_errors(K, params):
    # A closed loop that overflows has no poles to speak of: NaN poles, not stable, no LinAlgError.
    try:
        d = from_gains(K, BalanceParams(**params))
    except FootlabError:
        return
    s = d.structure
    assert s.stable is (bool(np.all(np.isfinite(s.poles))) and s.stability_margin < 1)


@settings(max_examples=60, deadline=None)
@given(
    cols=st.dictionaries(
        st.sampled_from(["ml", "inertia", "g", "ts"]), st.lists(EXTREME, min_size=3, max_size=3), max_size=4
    ),
    q=st.lists(st.lists(EXTREME | st.just(0.0), min_size=4, max_size=4), min_size=3, max_size=3),
)
def test_extreme_tables_answer_or_refuse_with_footlab_errors(cols, q):
    from footlab.sim.design import design_table

    try:
        t = design_table("coupled", **cols, Q_diag=q)
    except FootlabError:
        return
    for i, e in enumerate(t.errors):
        assert (e is None) == bool(np.isfinite(t.K[i]).all()), (i, e)
