"""Optimal tension distribution (OSQP) against independent QP solutions.

The QP  min |t - t_ref|^2  s.t.  W t = w,  lo <= t <= hi  has 8 unknowns and 6
equalities, so its feasible set is a 2-D polytope in W's null space. The exact
optimum is found here by enumerating active sets (at most 2 active bounds in
2-D, KKT solve for each, keep the best feasible one) and cross-checked with
scipy's SLSQP.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from cdli_hil.control.otd import TensionDistributor, slack_lower_bound
from cdli_hil.kinematics.geometry import cable_vectors, wrench_matrix

# --------------------------------------------------------------------- helpers


def random_pose(rng: np.random.Generator, platform) -> np.ndarray:
    offset = rng.uniform([-0.3, -0.05, -0.08, -0.15, -0.15, -0.15], [0.3, 0.05, 0.08, 0.15, 0.15, 0.15])
    return platform.home + offset


def w_at(pose: np.ndarray, platform) -> np.ndarray:
    r, _, units = cable_vectors(pose, platform.anchors, platform.attachments)
    return wrench_matrix(r, units)


def exact_qp(w_mat, wrench, ref, lo, hi, tol=1e-7):
    """Exact minimiser of |t - ref|^2 on {W t = w, lo <= t <= hi} by active-set
    enumeration, or None when infeasible."""
    m = w_mat.shape[1]
    lo = np.broadcast_to(np.asarray(lo, float), (m,))
    hi = np.broadcast_to(np.asarray(hi, float), (m,))
    best, best_obj = None, np.inf
    bounds = [(i, lo[i]) for i in range(m)] + [(i, hi[i]) for i in range(m)]
    candidates = [()] + [(b,) for b in bounds] + list(combinations(bounds, 2))
    for active in candidates:
        if len({i for i, _ in active}) < len(active):
            continue
        rows = [w_mat] + [np.eye(m)[[i]] for i, _ in active]
        a = np.vstack(rows)
        b = np.concatenate([wrench, [v for _, v in active]])
        k = a.shape[0]
        kkt = np.block([[np.eye(m), a.T], [a, np.zeros((k, k))]])
        try:
            sol = np.linalg.solve(kkt, np.concatenate([ref, b]))
        except np.linalg.LinAlgError:
            continue
        t = sol[:m]
        if np.any(t < lo - tol) or np.any(t > hi + tol):
            continue
        if np.linalg.norm(w_mat @ t - wrench) > 1e-6 * max(1.0, np.linalg.norm(wrench)):
            continue
        obj = float(np.sum((t - ref) ** 2))
        if obj < best_obj:
            best, best_obj = t, obj
    return best


def slsqp_qp(w_mat, wrench, ref, lo, hi, x0):
    m = w_mat.shape[1]
    lo = np.broadcast_to(np.asarray(lo, float), (m,))
    hi = np.broadcast_to(np.asarray(hi, float), (m,))
    res = minimize(
        lambda t: float(np.sum(((t - ref) / 1000.0) ** 2)),  # scaled for SLSQP
        x0,
        jac=lambda t: 2 * (t - ref) / 1e6,
        method="SLSQP",
        bounds=list(zip(lo, hi)),
        constraints=[{"type": "eq", "fun": lambda t: (w_mat @ t - wrench) / 1000.0, "jac": lambda t: w_mat / 1000.0}],
        options={"ftol": 1e-15, "maxiter": 500},
    )
    assert res.success, res.message
    return res.x


def check_solution(res, w_mat, wrench, ref, lo, hi):
    assert res.solved, res.status
    assert res.status == "OSQP_SOLVED" or "SOLVED" in res.status
    t = res.tensions
    assert t.shape == (8,)
    assert np.linalg.norm(w_mat @ t - wrench) <= 1e-3 * np.linalg.norm(wrench) + 1e-9
    assert res.residual == pytest.approx(np.linalg.norm(w_mat @ t - wrench), rel=1e-9, abs=1e-12)
    lo_a = np.broadcast_to(lo, (8,))
    hi_a = np.broadcast_to(hi, (8,))
    assert np.all(t >= lo_a - 1e-6), t
    assert np.all(t <= hi_a + 1e-6), t
    exact = exact_qp(w_mat, wrench, ref, lo_a, hi_a)
    assert exact is not None
    obj = float(np.sum((t - ref) ** 2))
    obj_exact = float(np.sum((exact - ref) ** 2))
    assert obj == pytest.approx(obj_exact, rel=1e-3, abs=1e-6)
    np.testing.assert_allclose(t, exact, atol=1e-2)
    return exact


# ------------------------------------------------------------------------ tests


def test_random_feasible_cases_match_independent_solvers(config, left):
    t_min, t_max = config.tension.min_n, config.tension.max_n
    t_ref = config.tension.reference_n
    rng = np.random.default_rng(100)
    otd = TensionDistributor(8, t_min, t_max)
    n_active_bound = 0
    for k in range(40):
        pose = random_pose(rng, left)
        w_mat = w_at(pose, left)
        wrench = w_mat @ rng.uniform(200, 1500, size=8)
        ref = np.full(8, t_ref) if k % 2 == 0 else rng.uniform(0.0, 2500.0, size=8)
        res = otd.solve(w_mat, wrench, ref)
        exact = check_solution(res, w_mat, wrench, ref, t_min, t_max)
        if np.any(np.isclose(exact, t_min, atol=1e-6)) or np.any(np.isclose(exact, t_max, atol=1e-6)):
            n_active_bound += 1
        if k < 10:
            sl = slsqp_qp(w_mat, wrench, ref, t_min, t_max, np.full(8, (t_min + t_max) / 2))
            assert np.sum((res.tensions - ref) ** 2) == pytest.approx(np.sum((sl - ref) ** 2), rel=1e-3)
            np.testing.assert_allclose(res.tensions, sl, atol=1e-2)
    # The cases exercise active bounds, not only the unconstrained optimum.
    assert n_active_bound >= 5


def test_unconstrained_case_equals_kkt_projection(config, left):
    """No bound active: t = ref + W^T (W W^T)^-1 (w - W ref)."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    rng = np.random.default_rng(101)
    otd = TensionDistributor(8, t_min, t_max)
    for _ in range(10):
        w_mat = w_at(random_pose(rng, left), left)
        ref = rng.uniform(700, 900, size=8)
        wrench = w_mat @ (ref + rng.uniform(-50, 50, size=8))
        t_kkt = ref + w_mat.T @ np.linalg.solve(w_mat @ w_mat.T, wrench - w_mat @ ref)
        assert np.all((t_kkt > t_min) & (t_kkt < t_max))
        res = otd.solve(w_mat, wrench, ref)
        assert res.solved
        np.testing.assert_allclose(res.tensions, t_kkt, atol=1e-3)


def test_zero_wrench_reference_in_null_space_is_returned(config, left):
    """If the reference already balances the wrench it is the optimum."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    rng = np.random.default_rng(102)
    otd = TensionDistributor(8, t_min, t_max)
    w_mat = w_at(random_pose(rng, left), left)
    ref = rng.uniform(300, 1200, size=8)
    res = otd.solve(w_mat, w_mat @ ref, ref)
    assert res.solved
    np.testing.assert_allclose(res.tensions, ref, atol=1e-4)


@pytest.mark.parametrize(
    "wrench",
    [
        [0.0, 0.0, 1e6, 0.0, 0.0, 0.0],
        [0.0, 0.0, -1e6, 0.0, 0.0, 0.0],
        [1e6, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 1e5],
    ],
    ids=["+z", "-z", "+x", "+mz"],
)
def test_infeasible_wrench_is_not_solved(wrench, config, left):
    t_min, t_max = config.tension.min_n, config.tension.max_n
    t_ref = config.tension.reference_n
    rng = np.random.default_rng(103)
    otd = TensionDistributor(8, t_min, t_max)
    w_mat = w_at(random_pose(rng, left), left)
    wrench = np.array(wrench)
    res = otd.solve(w_mat, wrench, np.full(8, t_ref))
    assert not res.solved
    assert "INFEASIBLE" in res.status or "SOLVED" not in res.status
    assert res.residual == float("inf")
    # After an infeasible cycle the same instance solves a feasible one correctly.
    good = w_mat @ rng.uniform(200, 1500, size=8)
    check_solution(otd.solve(w_mat, good, np.full(8, t_ref)), w_mat, good, np.full(8, t_ref), t_min, t_max)


def test_warm_resolve_along_slow_trajectory(config, left):
    """One instance, 60 cycles of slowly changing pose, wrench and reference."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    t_ref = config.tension.reference_n
    rng = np.random.default_rng(104)
    otd = TensionDistributor(8, t_min, t_max)
    p0, p1 = random_pose(rng, left), random_pose(rng, left)
    t0, t1 = rng.uniform(200, 1500, size=8), rng.uniform(200, 1500, size=8)
    for s in np.linspace(0.0, 1.0, 60):
        pose = (1 - s) * p0 + s * p1
        w_mat = w_at(pose, left)
        wrench = w_mat @ ((1 - s) * t0 + s * t1)
        ref = np.full(8, t_ref) + 100.0 * np.sin(2 * np.pi * s + np.arange(8))
        res = otd.solve(w_mat, wrench, ref)
        check_solution(res, w_mat, wrench, ref, t_min, t_max)


def test_alternating_problems_do_not_leak_state(config, left):
    """Two unrelated problems alternated on one instance give the same answers
    as fresh instances."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    rng = np.random.default_rng(105)
    problems = []
    for _ in range(2):
        w_mat = w_at(random_pose(rng, left), left)
        problems.append((w_mat, w_mat @ rng.uniform(200, 1500, size=8), rng.uniform(50, 1500, size=8)))
    fresh = [TensionDistributor(8, t_min, t_max).solve(*p).tensions for p in problems]
    shared = TensionDistributor(8, t_min, t_max)
    for k in range(6):
        i = k % 2
        res = shared.solve(*problems[i])
        assert res.solved
        np.testing.assert_allclose(res.tensions, fresh[i], atol=1e-3)


def test_narrowed_bounds_are_honoured_and_then_released(config, left):
    t_min, t_max = config.tension.min_n, config.tension.max_n
    t_ref = config.tension.reference_n
    rng = np.random.default_rng(106)
    otd = TensionDistributor(8, t_min, t_max)
    found = 0
    for _ in range(30):
        w_mat = w_at(random_pose(rng, left), left)
        wrench = w_mat @ rng.uniform(200, 1500, size=8)
        ref = np.full(8, t_ref)
        base = otd.solve(w_mat, wrench, ref)
        assert base.solved
        # Force cable i above its free value and cable j below its free value.
        i, j = rng.choice(8, size=2, replace=False)
        lower = np.full(8, t_min)
        upper = np.full(8, t_max)
        lower[i] = base.tensions[i] + 100.0
        upper[j] = max(t_min + 1.0, base.tensions[j] - 50.0)
        if exact_qp(w_mat, wrench, ref, lower, upper) is None:
            res = otd.solve(w_mat, wrench, ref, lower=lower, upper=upper)
            assert not res.solved
            continue
        found += 1
        res = otd.solve(w_mat, wrench, ref, lower=lower, upper=upper)
        check_solution(res, w_mat, wrench, ref, lower, upper)
        assert res.tensions[i] >= lower[i] - 1e-6
        assert res.tensions[j] <= upper[j] + 1e-6
        # The next cycle without narrowed bounds returns to the free optimum.
        again = otd.solve(w_mat, wrench, ref)
        np.testing.assert_allclose(again.tensions, base.tensions, atol=1e-3)
    assert found >= 10


def test_released_cable_bounds_for_interference(config, left):
    """A cable held at its minimum (the paper's release during a crossing)."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    t_ref = config.tension.reference_n
    rng = np.random.default_rng(107)
    otd = TensionDistributor(8, t_min, t_max)
    checked = 0
    for _ in range(20):
        w_mat = w_at(random_pose(rng, left), left)
        wrench = w_mat @ rng.uniform(200, 1500, size=8)
        ref = np.full(8, t_ref)
        upper = np.full(8, t_max)
        upper[5] = t_min  # cable 6 released
        if exact_qp(w_mat, wrench, ref, t_min, upper) is None:
            continue
        checked += 1
        res = otd.solve(w_mat, wrench, ref, upper=upper)
        check_solution(res, w_mat, wrench, ref, t_min, upper)
        assert res.tensions[5] == pytest.approx(t_min, abs=1e-6)
    assert checked >= 3


def test_rotating_frame_and_wrench_together_leaves_tensions_unchanged(config, left):
    """Physics sanity: the tensions depend only on the wrench expressed with
    the same W; rotating frame and wrench together leaves t unchanged."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    t_ref = config.tension.reference_n
    rng = np.random.default_rng(108)
    w_mat = w_at(random_pose(rng, left), left)
    wrench = w_mat @ rng.uniform(200, 1500, size=8)
    q = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    big = np.block([[q, np.zeros((3, 3))], [np.zeros((3, 3)), q]])
    ref = np.full(8, t_ref)
    a = TensionDistributor(8, t_min, t_max).solve(w_mat, wrench, ref)
    b = TensionDistributor(8, t_min, t_max).solve(big @ w_mat, big @ wrench, ref)
    assert a.solved and b.solved
    np.testing.assert_allclose(a.tensions, b.tensions, atol=1e-3)


def test_early_stopped_answers_are_the_exact_optimum(config, left):
    """The first, loosely converged solve is kept only with an optimality
    certificate: in narrow, step-limited boxes (many active bounds) the answer
    is the exact optimum to 1e-6 N, and an elastic distributor's answer is
    that of a tightly converged one."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    t_ref = config.tension.reference_n
    rng = np.random.default_rng(7)
    otd = TensionDistributor(8, t_min, t_max)
    elastic = TensionDistributor(8, t_min, t_max, elastic_penalty=1e6)
    tight = TensionDistributor(8, t_min, t_max, eps_ladder=(1e-8,), elastic_penalty=1e6)
    ref = np.full(8, t_ref)
    active = 0
    for _ in range(60):
        w_mat = w_at(random_pose(rng, left), left)
        centre = rng.uniform(200, 1400, size=8)
        wrench = w_mat @ (centre + rng.uniform(-10.0, 10.0, size=8))
        lo, hi = centre - 15.0, centre + 15.0
        res = otd.solve(w_mat, wrench, ref, lo, hi)
        exact = exact_qp(w_mat, wrench, ref, lo, hi)
        assert res.solved and exact is not None
        np.testing.assert_allclose(res.tensions, exact, atol=1e-6)
        active += int(np.sum(np.isclose(exact, lo, atol=1e-6) | np.isclose(exact, hi, atol=1e-6)))
        # Off equilibrium: the box cannot balance this wrench, the slack takes the rest.
        off = wrench + rng.normal(0.0, 40.0, size=6)
        got, want = elastic.solve(w_mat, off, ref, lo, hi), tight.solve(w_mat, off, ref, lo, hi)
        assert got.solved and want.solved
        np.testing.assert_allclose(got.tensions, want.tensions, atol=1e-4)
        assert got.slack == pytest.approx(want.slack, rel=1e-6, abs=1e-6)
    assert active >= 60  # on average at least one active bound per case


def test_slack_lower_bound_never_exceeds_the_elastic_slack(config, left):
    """The bound that lets a yielding ramp skip its solve: below the slack of
    the elastic OTD for any direction, and close to it along the OTD's own
    residual (the smallest residual's direction, up to the tension cost)."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    t_ref = config.tension.reference_n
    rng = np.random.default_rng(5)
    elastic = TensionDistributor(8, t_min, t_max, elastic_penalty=1e6)
    ref = np.full(8, t_ref)
    for _ in range(40):
        w_mat = w_at(random_pose(rng, left), left)
        centre = rng.uniform(200, 1400, size=8)
        lo, hi = centre - 15.0, centre + 15.0
        wrench = w_mat @ centre + rng.normal(0.0, 60.0, size=6)  # out of the box's reach
        res = elastic.solve(w_mat, wrench, ref, lo, hi)
        assert res.solved and res.slack > 0.5
        round_off = 1e-9 * res.slack
        for _ in range(20):
            assert slack_lower_bound(w_mat, wrench, lo, hi, rng.normal(size=6)) <= res.slack + round_off
        along = slack_lower_bound(w_mat, wrench, lo, hi, wrench - w_mat @ res.tensions)
        assert res.slack - 1e-2 <= along <= res.slack + round_off
