"""The batched LQR solver against closed forms, python-control and a 40-digit reference."""

import subprocess
import sys

import control
import numpy as np
import pytest
from mp_reference import dlqr_mp

from footlab.sim import BalanceParams, DesignError
from footlab.sim.design import design_arrays
from footlab.sim.lqr import diagnose, dlqr, dlqr_batch
from footlab.sim.model import integrator_plant


@pytest.mark.parametrize("q, r", [(1.0, 1.0), (4.0, 0.25), (1e-6, 1e3), (1e6, 1e-3)])
def test_scalar_integrator_closed_form(q, r):
    # x+ = x + u: P² - qP - qr = 0, K = P / (r + P)
    P = (q + np.sqrt(q * q + 4 * q * r)) / 2
    K, Ps = dlqr([[1.0]], [[1.0]], [[q]], [[r]])
    assert Ps[0, 0] == pytest.approx(P, rel=1e-12)
    assert K[0, 0] == pytest.approx(P / (r + P), rel=1e-12)


@pytest.mark.parametrize("n, m", [(1, 1), (2, 1), (3, 1), (3, 2), (4, 2), (5, 3), (6, 2), (2, 3)])
def test_batch_matches_control_dlqr_on_random_systems(n, m):
    rng = np.random.default_rng(n * 10 + m)
    N = 40
    A = rng.normal(size=(N, n, n)) * 0.6
    B = rng.normal(size=(N, n, m))
    Lq = rng.normal(size=(N, n, n))
    Lr = rng.normal(size=(N, m, m))
    Q = Lq @ np.swapaxes(Lq, 1, 2) + 0.1 * np.eye(n)
    R = Lr @ np.swapaxes(Lr, 1, 2) + 0.1 * np.eye(m)
    sol = dlqr_batch(A, B, Q, R)
    assert sol.errors == [None] * N
    for i in range(N):
        Kr, Sr, _ = control.dlqr(A[i], B[i], Q[i], R[i], method="scipy")
        np.testing.assert_allclose(
            sol.K[i], Kr, rtol=1e-8, atol=1e-12 * np.abs(Kr).max(), err_msg=f"item {i}"
        )
        np.testing.assert_allclose(sol.P[i], Sr, rtol=1e-8, atol=1e-12 * np.abs(Sr).max())


def _paper_family(N, seed):
    rng = np.random.default_rng(seed)
    ml = rng.uniform(20, 50, N)
    inertia = ml * rng.uniform(1.2, 2.0, N)
    ts = 10 ** rng.uniform(-3.3, -2, N)
    Q = np.array([np.diag(q) for q in 10 ** rng.uniform(-2, 2, (N, 4))])
    R = np.array([np.diag(r) for r in 10 ** rng.uniform(-2, 2, (N, 2))])
    return ml, inertia, np.full(N, 9.81), ts, Q, R


def test_batch_matches_40_digit_reference_on_every_gain():
    # On the paper's plant (ts ~ 1 ms, P ~ 1e8) control.dlqr itself is off by up to ~1e-4
    # on the small I1 gain (and ~1e-7 of |K|), so the elementwise 1e-8 check is against
    # mpmath, and control.dlqr must be no closer to it than we are.
    N = 12
    ml, inertia, g, ts, Q, R = _paper_family(N, seed=7)
    K, _, errors = design_arrays("coupled", ml, inertia, g, ts, Q, R)
    assert errors == [None] * N
    A, B = integrator_plant(ml, inertia, g, ts, np.eye(2))
    for i in range(N):
        Kd, _, _ = control.dlqr(A[i], B[i], Q[i], R[i], method="scipy")
        Km = dlqr_mp(A[i], B[i], Q[i], R[i], Kd)
        np.testing.assert_allclose(K[i], Km, rtol=1e-8, atol=0, err_msg=f"item {i}, ts = {ts[i]:.2g} s")
        ours, theirs = (np.max(np.abs(k - Km) / np.abs(Km)) for k in (K[i], Kd))
        assert ours <= max(theirs, 1e-12), f"item {i}: control.dlqr {theirs:.2g} beat us {ours:.2g}"


def test_hardest_designs_of_the_family_match_the_40_digit_reference():
    # Of these 10,000 designs (the benchmark's), the first six are where the plain doubling
    # run to convergence was off by 3e-7 to 9e-7 on a weakly weighted integral gain; the
    # other four have the slowest closed loops (poles nearest z = 1). The Newton step must
    # bring every gain within 1e-8 of the 40-digit reference.
    ml, inertia, g, ts, Q, R = _paper_family(10_000, seed=0)
    _, K, errors = design_arrays("coupled", ml, inertia, g, ts, Q, R)
    assert errors == [None] * 10_000
    A, B = integrator_plant(ml, inertia, g, ts, np.eye(2))
    rho = np.abs(np.linalg.eigvals(A - B @ K)).max(axis=1)
    for i in [3032, 3831, 6106, 7069, 7716, 9742, *np.argsort(rho)[-4:]]:
        Kd, _, _ = control.dlqr(A[i], B[i], Q[i], R[i], method="scipy")
        Km = dlqr_mp(A[i], B[i], Q[i], R[i], Kd)
        np.testing.assert_allclose(K[i], Km, rtol=1e-8, atol=0, err_msg=f"item {i}, |z| = {rho[i]:.7f}")


def test_shift_changes_the_speed_not_the_answer():
    ml, inertia, g, ts, Q, R = _paper_family(300, seed=12)
    A, B = integrator_plant(ml, inertia, g, ts, np.eye(2))
    plain = dlqr_batch(A, B, Q, R, shift=0.0)
    shifted = dlqr_batch(A, B, Q, R, shift=1.0 - 1.0 * ts)
    assert plain.errors == shifted.errors == [None] * 300
    np.testing.assert_allclose(shifted.K, plain.K, rtol=1e-9, atol=0)


def test_batch_is_more_accurate_than_control_dlqr_at_the_paper_defaults():
    ml, inertia, g, ts = 34.29, 52.39, 9.81, 0.001
    K, _, _ = design_arrays("coupled", ml, inertia, g, ts)
    A, B = integrator_plant(ml, inertia, g, ts, np.eye(2))
    Kd, _, _ = control.dlqr(A, B, np.eye(4), np.eye(2), method="scipy")
    Km = dlqr_mp(A, B, np.eye(4), np.eye(2), Kd)
    ours = np.max(np.abs(K[0] - Km) / np.abs(Km))
    theirs = np.max(np.abs(Kd - Km) / np.abs(Km))
    # I1 is ~3e-6 of P here, so double precision resolves it to ~1e-10 relative at best
    assert ours < 1e-9, f"batched designer off the 40-digit reference by {ours:.2g} (relative)"
    assert ours < theirs, f"control.dlqr ({theirs:.2g}) beat the batched designer ({ours:.2g})"


def test_weights_twenty_decades_apart_still_match_the_40_digit_reference():
    # Q and R entries from 3e-12 to 3e10: the shifted pencil is ill-conditioned and one
    # Newton step left the gains 8e-4 (of |K|) off, with a Riccati residual (5.6e-11 of |P|)
    # that passed the check. The residual scaled by P's diagonal (4e-6) calls for more steps.
    A, B = integrator_plant(34.29, 52.39, 9.81, 0.001, np.eye(2))
    Q = np.diag([4.136e-09, 2.776e-12, 2.506e10, 4.634e-04])
    R = np.diag([4.706e-12, 5.056e-12])
    K, _, errors = design_arrays("coupled", 34.29, 52.39, 9.81, 0.001, Q[None], R[None])
    assert errors == [None]
    K = K[0]
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1
    Km = dlqr_mp(A, B, Q, R, K, iters=12)
    err = np.max(np.abs(K - Km)) / np.max(np.abs(Km))
    assert err < 1e-10, f"gains off the 40-digit reference by {err:.2g} of |K|"


def test_one_bad_item_does_not_spoil_the_batch():
    ml, inertia, g, ts, Q, R = _paper_family(5, seed=3)
    Q[2] = 0.0  # integrators unweighted: (A, Q) not detectable
    K, _, errors = design_arrays("coupled", ml, inertia, g, ts, Q, R)
    assert [e is None for e in errors] == [True, True, False, True, True]
    assert "not detectable" in errors[2] and "z = 1" in errors[2]
    assert np.isnan(K[2]).all() and np.isfinite(K[[0, 1, 3, 4]]).all()


def test_threads_split_a_large_stack_without_changing_any_answer():
    # Two slices on two threads: a bad item in either slice is still refused by itself,
    # and every other gain is bit-for-bit what one thread computes.
    ml, inertia, g, ts, Q, R = _paper_family(2 * 2048, seed=5)
    Q[[10, 3000]] = 0.0
    one = design_arrays("coupled", ml, inertia, g, ts, Q, R, threads=1)
    two = design_arrays("coupled", ml, inertia, g, ts, Q, R, threads=2)
    assert [i for i, e in enumerate(two[2]) if e] == [10, 3000]
    assert two[2] == one[2]
    np.testing.assert_array_equal(two[0], one[0])


def test_unstabilisable_system_is_named():
    # Eq. 11 as printed: A = I, B with rank 2 < 3 leaves θ̇ - a1 - a2 untouched at z = 1.
    B = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(DesignError, match=r"not stabilisable: the mode at z = 1 \(1·x0 -1·x1 -1·x2\)"):
        dlqr(np.eye(3), B, np.eye(3), np.eye(2))


def test_undetectable_system_is_named():
    A, B = integrator_plant(34.29, 52.39, 9.81, 0.001, np.eye(2))
    with pytest.raises(
        DesignError, match=r"\(A, Q\) is not detectable: Q puts no weight on the mode at z = 1"
    ):
        dlqr(A, B, np.diag([1.0, 1.0, 0.0, 0.0]), np.eye(2), ["theta", "theta_dot", "a_left", "a_right"])


def test_ill_conditioned_weights_give_a_checked_answer_or_a_reason():
    # Weights from 1e-12 to 1e12: every answer must be a stabilising solution of its own
    # Riccati equation, checked here with numpy (not the kernel's arithmetic): the closed
    # loop inside the unit disc, P symmetric positive semidefinite, K the gain of P, and the
    # residual of A'PA - P + Q - A'PB (R + B'PB)^-1 B'PA small. Anything else must say why.
    rng = np.random.default_rng(11)
    N = 300
    Q = np.array([np.diag(q) for q in 10.0 ** rng.uniform(-12, 12, (N, 4))])
    R = np.array([np.diag(r) for r in 10.0 ** rng.uniform(-12, 12, (N, 2))])
    A, B = integrator_plant(34.29, 52.39, 9.81, 0.001, np.eye(2))
    A, B = np.broadcast_to(A, (N, 4, 4)), np.broadcast_to(B, (N, 4, 2))
    sol = dlqr_batch(A, B, Q, R)
    refused = []
    for i in range(N):
        if sol.errors[i]:
            assert "Riccati" in sol.errors[i] or "detectable" in sol.errors[i], sol.errors[i]
            assert np.isnan(sol.K[i]).all()
            refused.append(i)
            continue
        a, b, q, r, K, P = A[i], B[i], Q[i], R[i], sol.K[i], sol.P[i]
        assert np.max(np.abs(np.linalg.eigvals(a - b @ K))) < 1, f"item {i}: not stabilising"
        scale = max(1.0, np.abs(P).max())
        assert np.abs(P - P.T).max() <= 1e-12 * scale, f"item {i}: P not symmetric"
        assert np.linalg.eigvalsh(P)[0] >= -1e-12 * scale, f"item {i}: P not positive semidefinite"
        K_from_P = np.linalg.solve(r + b.T @ P @ b, b.T @ P @ a)
        np.testing.assert_allclose(K, K_from_P, rtol=1e-6, atol=1e-9 * np.abs(K).max())
        residual = a.T @ P @ a - P + q - a.T @ P @ b @ K_from_P
        # the solver's own acceptance is 1e-9 of |P|, measured in its own arithmetic
        assert np.abs(residual).max() <= 1e-9 * scale, (
            f"item {i}: Riccati residual {np.abs(residual).max() / scale:.2g} of |P|"
        )
    # README ("Extreme weights"): 295 solved and 5 refused with numba 0.68 and numpy 2.4.
    # The refused ones are at the edge of what double precision resolves (weights about 18 to
    # 21 decades apart), where the compiled kernel's rounding (another CPU's FMA, another
    # LLVM) may tip one or two either way; a solver that refuses more than that has regressed.
    assert N - len(refused) >= 293, f"{N - len(refused)}/{N} designs solved; refused {refused}"


def test_numerically_undetectable_weights_are_refused_with_their_reason():
    # One of the 300 designs above: Q's weight on a_right (1.4e-8) is 1e-19 of its weight on
    # a_left (1.2e11), far below what double precision resolves in a sum of both. Nothing
    # solves it, and the PBH test says why, with the ratio of the two weights.
    A, B = integrator_plant(34.29, 52.39, 9.81, 0.001, np.eye(2))
    q = [29.17713069546272, 0.0015192555312532714, 119116289650.25601, 1.3822784531105118e-08]
    r = [2.0081991629501693e-10, 3753303160.4994144]
    with pytest.raises(DesignError) as e:
        dlqr(A, B, np.diag(q), np.diag(r), ["theta", "theta_dot", "a_left", "a_right"])
    assert str(e.value) == (
        "(A, Q) is numerically undetectable: Q's weight on the mode at z = 1 (1·a_right) is "
        f"{q[3] / q[2]:.1g} of its largest weight, below what double precision can resolve; "
        "bring the weights within ~1e12 of each other"
    )


def test_diagnose_names_the_eigenvector_of_each_mode():
    # Q on the integrators only leaves the pendulum's unstable mode unweighted: z = 1 + ts w,
    # w = sqrt(m g l / I), eigenvector [1, w] (θ̇ = w θ), i.e. 1/w·θ + 1·θ̇ scaled to its
    # largest entry.
    p = BalanceParams()
    A, B = integrator_plant(p.ml, p.inertia, p.g, p.ts, np.eye(2))
    w = np.sqrt(p.ml * p.g / p.inertia)
    why = diagnose(A, B, np.diag([0.0, 0.0, 1.0, 1.0]), ["theta", "theta_dot", "a_left", "a_right"])
    assert why == (
        f"(A, Q) is not detectable: Q puts no weight on the mode at z = {1 + p.ts * w:.6g} "
        f"({1 / w:.3g}·theta +1·theta_dot), so nothing makes LQR stabilise it; give it weight in Q"
    )


@pytest.mark.parametrize(
    "block, mode",
    [([[1, 1], [1, 1]], "1·a_left -1·a_right"), ([[1, -1], [-1, 1]], "1·a_left +1·a_right")],
    ids=["Q on the sum only", "Q on the difference only"],
)
def test_diagnose_finds_the_unweighted_combination_of_a_repeated_mode(block, mode):
    # The integrators share z = 1: Q may weigh a_left and a_right each (the eigenvectors eig
    # returns) and not their difference (Q weighs only their sum), or the other way round.
    A, B = integrator_plant(34.29, 52.39, 9.81, 0.001, np.eye(2))
    Q = np.zeros((4, 4))
    Q[:2, :2], Q[2:, 2:] = np.eye(2), block
    assert diagnose(A, B, Q, ["theta", "theta_dot", "a_left", "a_right"]) == (
        f"(A, Q) is not detectable: Q puts no weight on the mode at z = 1 ({mode}), "
        "so nothing makes LQR stabilise it; give it weight in Q"
    )


def test_nearly_unstabilisable_input_is_solved_or_refused_clearly():
    A, B = integrator_plant(34.29, 52.39, 9.81, 0.001, np.eye(2))
    for eps in (1e-3, 1e-9, 0.0):
        Bn = B.copy()
        Bn[3, 1] = eps * 0.001  # the right ankle's torque barely reaches its integrator
        Bn[2, 1] = eps * 0.001
        sol = dlqr_batch(A[None], Bn[None], np.eye(4)[None], np.eye(2)[None])
        if sol.errors[0] is None:
            assert np.max(np.abs(np.linalg.eigvals(A - Bn @ sol.K[0]))) < 1
        else:
            assert "not stabilisable" in sol.errors[0] or "Riccati" in sol.errors[0]
    assert "not stabilisable" in sol.errors[0], "eps = 0: a_right is unreachable and sits at z = 1"


def test_kernel_is_compiled_for_the_process_when_nothing_can_hold_its_cache():
    # A read-only install and a read-only home: numba finds nowhere to cache. The kernel is
    # then compiled for the process alone, with a warning that says what to set.
    code = """
import warnings
import numba.core.caching
numba.core.caching.CacheImpl._locator_classes = []  # as if no directory were writable
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    from footlab.sim.lqr import dlqr
    K, P = dlqr([[1.0]], [[1.0]], [[1.0]], [[1.0]])
print(float(K[0, 0]), float(P[0, 0]), any("NUMBA_CACHE_DIR" in str(w.message) for w in caught))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    K, P, warned = r.stdout.split()
    golden = (1 + 5**0.5) / 2  # x+ = x + u, q = r = 1: P² - P - 1 = 0, K = P / (1 + P)
    assert float(P) == pytest.approx(golden, rel=1e-12)
    assert float(K) == pytest.approx(golden / (1 + golden), rel=1e-12)
    assert warned == "True"
