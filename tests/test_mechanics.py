"""Mechanics of the CDLI: kinematics, DKP, wrench closure, cable interference, gait.

Every check compares the code with an independent computation of the same
physical quantity (explicit loops, scipy's rotations, brute-force minimisation,
a differently posed optimisation problem) so that a wrong formula fails.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear, minimize
from scipy.spatial.transform import Rotation

from cdli_hil.control.gait import GaitTrajectory
from cdli_hil.interference.distances import CablePairs, common_perpendicular, pair_distances
from cdli_hil.kinematics.dkp import solve_dkp
from cdli_hil.kinematics.geometry import (
    cable_lengths,
    cable_vectors,
    rotation_matrix,
    rotation_vector,
    wrench_matrix,
)
from cdli_hil.kinematics.workspace import closure_margin, wrench_feasible

# --------------------------------------------------------------------- helpers


def random_pose(rng: np.random.Generator, home: np.ndarray) -> np.ndarray:
    """A workspace pose near home: +-0.3/0.05/0.08 m, angles +-0.15 rad."""
    offset = rng.uniform(
        [-0.3, -0.05, -0.08, -0.15, -0.15, -0.15], [0.3, 0.05, 0.08, 0.15, 0.15, 0.15]
    )
    return home + offset


def rot(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix from scipy (independent of the code's Rodrigues)."""
    return Rotation.from_rotvec(rotvec).as_matrix()


def rotation_angle_between(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle of r_a^T r_b, via scipy."""
    return float(np.linalg.norm(Rotation.from_matrix(r_a.T @ r_b).as_rotvec()))


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def independent_wrench(pose: np.ndarray, anchors: np.ndarray, attachments: np.ndarray) -> np.ndarray:
    """W built by an explicit loop, with scipy's rotation matrix."""
    r_mat = rot(pose[3:])
    cols = []
    for a, b in zip(anchors, attachments):
        rb = r_mat @ b
        u = unit(a - (pose[:3] + rb))
        cols.append(np.concatenate((u, np.cross(rb, u))))
    return np.array(cols).T


# ------------------------------------------------------------------ kinematics


def test_cable_lengths_match_independent_inverse_kinematics(config):
    rng = np.random.default_rng(1)
    for platform in config.platforms:
        for _ in range(50):
            pose = random_pose(rng, platform.home)
            r_mat = rot(pose[3:])
            expected = np.array(
                [np.linalg.norm(a - (pose[:3] + r_mat @ b)) for a, b in zip(platform.anchors, platform.attachments)]
            )
            got = cable_lengths(pose, platform.anchors, platform.attachments)
            assert got.shape == (8,)
            np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_cable_lengths_at_home_pose_by_hand(left):
    # At home (no rotation) the attachment point is simply home + b.
    expected = np.linalg.norm(left.anchors - (left.home[:3] + left.attachments), axis=1)
    np.testing.assert_allclose(cable_lengths(left.home, left.anchors, left.attachments), expected, atol=1e-14)


def test_cable_vectors_units_point_from_platform_to_anchor(left):
    rng = np.random.default_rng(2)
    pose = random_pose(rng, left.home)
    r, lengths, units = cable_vectors(pose, left.anchors, left.attachments)
    attach_world = pose[:3] + r
    np.testing.assert_allclose(attach_world + lengths[:, None] * units, left.anchors, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(units, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(r, left.attachments @ rot(pose[3:]).T, atol=1e-14)


def test_rotation_matrix_matches_scipy_and_is_orthonormal():
    rng = np.random.default_rng(3)
    vectors = [rng.normal(size=3) * s for s in (1e-12, 1e-9, 1e-7, 1e-3, 0.5, 1.0, 2.0, 3.0) for _ in range(5)]
    for v in vectors:
        m = rotation_matrix(v)
        np.testing.assert_allclose(m, rot(v), atol=1e-13)
        np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-13)
        assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-13)


def test_rotation_vector_round_trips():
    rng = np.random.default_rng(4)
    for _ in range(500):
        direction = unit(rng.normal(size=3))
        r = direction * rng.uniform(0.0, 3.0)
        np.testing.assert_allclose(rotation_vector(rotation_matrix(r)), r, atol=1e-9)
    # Tiny angles, where the small-angle branches are used.
    for scale in (0.0, 1e-14, 1e-10, 1e-8, 1e-7, 1e-6):
        r = unit(rng.normal(size=3)) * scale
        np.testing.assert_allclose(rotation_vector(rotation_matrix(r)), r, atol=1e-15)


def test_rotation_vector_of_scipy_matrix():
    rng = np.random.default_rng(5)
    for _ in range(100):
        r = unit(rng.normal(size=3)) * rng.uniform(0.0, 3.0)
        np.testing.assert_allclose(rotation_vector(rot(r)), r, atol=1e-9)


def test_wrench_matrix_equals_explicit_sum_of_forces_and_moments(left):
    rng = np.random.default_rng(6)
    for _ in range(50):
        pose = random_pose(rng, left.home)
        r, _, units = cable_vectors(pose, left.anchors, left.attachments)
        w_mat = wrench_matrix(r, units)
        assert w_mat.shape == (6, 8)
        t = rng.uniform(0.0, 2000.0, size=8)
        r_mat = rot(pose[3:])
        force = np.zeros(3)
        moment = np.zeros(3)
        for i in range(8):
            rb = r_mat @ left.attachments[i]
            u = unit(left.anchors[i] - (pose[:3] + rb))
            force += t[i] * u
            moment += np.cross(rb, t[i] * u)
        np.testing.assert_allclose(w_mat @ t, np.concatenate((force, moment)), rtol=0, atol=1e-9)
        np.testing.assert_allclose(w_mat, independent_wrench(pose, left.anchors, left.attachments), atol=1e-12)


def test_wrench_matrix_is_minus_transpose_of_length_jacobian(left):
    """d(lengths) = -W^T [dp; dtheta] for a small translation and a small
    rotation applied in frame axes (R <- exp(dtheta) R)."""
    rng = np.random.default_rng(7)
    pose = random_pose(rng, left.home)
    r, l0, units = cable_vectors(pose, left.anchors, left.attachments)
    w_mat = wrench_matrix(r, units)
    h = 1e-6
    for k in range(6):
        twist = np.zeros(6)
        twist[k] = h
        plus, minus = pose.copy(), pose.copy()
        plus[:3] += twist[:3]
        minus[:3] -= twist[:3]
        plus[3:] = Rotation.from_matrix(rot(twist[3:]) @ rot(pose[3:])).as_rotvec()
        minus[3:] = Rotation.from_matrix(rot(-twist[3:]) @ rot(pose[3:])).as_rotvec()
        fd = (cable_lengths(plus, left.anchors, left.attachments)
              - cable_lengths(minus, left.anchors, left.attachments)) / (2 * h)
        np.testing.assert_allclose(fd, -w_mat[k], atol=1e-7)


# ------------------------------------------------------------------------- DKP


def _perturbed_start(rng: np.random.Generator, pose: np.ndarray) -> np.ndarray:
    start = pose.copy()
    start[:3] += unit(rng.normal(size=3)) * 0.01
    start[3:] = Rotation.from_matrix(rot(unit(rng.normal(size=3)) * 0.03) @ rot(pose[3:])).as_rotvec()
    return start


def test_dkp_recovers_pose_from_exact_lengths(left):
    rng = np.random.default_rng(10)
    for _ in range(40):
        true = random_pose(rng, left.home)
        lengths = cable_lengths(true, left.anchors, left.attachments)
        res = solve_dkp(lengths, left.anchors, left.attachments, _perturbed_start(rng, true))
        assert res.converged
        assert np.linalg.norm(res.pose[:3] - true[:3]) < 1e-9
        assert rotation_angle_between(rot(res.pose[3:]), rot(true[3:])) < 1e-9
        assert res.residual_rms_m < 1e-9
        assert 1 <= res.iterations <= 20


def test_dkp_with_config_parameters_converges(config, left):
    rng = np.random.default_rng(11)
    d = config.dkp
    for _ in range(10):
        true = random_pose(rng, left.home)
        lengths = cable_lengths(true, left.anchors, left.attachments)
        res = solve_dkp(
            lengths, left.anchors, left.attachments, _perturbed_start(rng, true),
            max_iterations=d.max_iterations, step_tolerance=d.step_tolerance, residual_limit_m=d.residual_limit_m,
        )
        assert res.converged
        assert np.linalg.norm(res.pose[:3] - true[:3]) < 1e-9


def test_dkp_quantised_lengths_error_within_linearised_bound(config, left):
    rng = np.random.default_rng(12)
    q = 5e-6
    for _ in range(30):
        true = random_pose(rng, left.home)
        exact = cable_lengths(true, left.anchors, left.attachments)
        lengths = np.round(exact / q) * q
        r, _, units = cable_vectors(true, left.anchors, left.attachments)
        jac = -wrench_matrix(r, units).T  # 8 x 6: d lengths / d twist
        bound = np.linalg.norm(np.linalg.pinv(jac), 2) * np.sqrt(8) * q / 2
        res = solve_dkp(lengths, left.anchors, left.attachments, _perturbed_start(rng, true),
                        max_iterations=config.dkp.max_iterations, step_tolerance=config.dkp.step_tolerance)
        assert res.converged
        pos_err = np.linalg.norm(res.pose[:3] - true[:3])
        ang_err = rotation_angle_between(rot(res.pose[3:]), rot(true[3:]))
        # 2 % slack for the linearisation (second-order terms are ~1e-10 here).
        assert pos_err <= 1.02 * bound, (pos_err, bound)
        assert ang_err <= 1.02 * bound, (ang_err, bound)
        # The least-squares error is also predicted to first order: dx = pinv(J) dl.
        dx = np.linalg.pinv(jac) @ (lengths - exact)
        np.testing.assert_allclose(res.pose[:3] - true[:3], dx[:3], atol=0.05 * bound + 1e-12)
        # RMS residual cannot exceed the quantisation error it came from.
        assert res.residual_rms_m <= q / 2 + 1e-12


def test_dkp_inconsistent_lengths_not_converged(left):
    rng = np.random.default_rng(13)
    for _ in range(5):
        true = random_pose(rng, left.home)
        lengths = cable_lengths(true, left.anchors, left.attachments)
        k = int(rng.integers(8))
        lengths[k] -= 0.5
        res = solve_dkp(lengths, left.anchors, left.attachments, _perturbed_start(rng, true), max_iterations=50)
        assert not res.converged
        assert res.residual_rms_m > 1e-4


def test_dkp_one_iteration_from_far_start_not_converged(left):
    rng = np.random.default_rng(14)
    true = random_pose(rng, left.home)
    lengths = cable_lengths(true, left.anchors, left.attachments)
    start = true.copy()
    start[:3] += np.array([0.2, -0.1, 0.1])
    start[3:] += np.array([0.1, -0.1, 0.1])
    res = solve_dkp(lengths, left.anchors, left.attachments, start, max_iterations=1)
    assert not res.converged
    assert res.iterations == 1


def test_dkp_residual_limit_is_enforced(left):
    """Noisy lengths: a least-squares pose exists but does not fit all lengths.
    Convergence follows the residual limit, whatever the step."""
    rng = np.random.default_rng(15)
    true = random_pose(rng, left.home)
    lengths = cable_lengths(true, left.anchors, left.attachments) + rng.normal(0.0, 1e-3, size=8)
    start = _perturbed_start(rng, true)
    strict = solve_dkp(lengths, left.anchors, left.attachments, start, max_iterations=50, residual_limit_m=1e-4)
    loose = solve_dkp(lengths, left.anchors, left.attachments, start, max_iterations=50, residual_limit_m=1e-2)
    assert strict.residual_rms_m > 1e-4
    assert not strict.converged
    assert loose.converged
    assert loose.residual_rms_m == pytest.approx(strict.residual_rms_m, rel=1e-9)
    # The loose result is the least-squares pose: its residual is orthogonal to J's columns.
    r, model, units = cable_vectors(loose.pose, left.anchors, left.attachments)
    gradient = wrench_matrix(r, units) @ (lengths - model)
    assert np.linalg.norm(gradient) < 1e-10
    # And never a converged result above its limit.
    for res, limit in ((strict, 1e-4), (loose, 1e-2)):
        assert not (res.converged and res.residual_rms_m >= limit)


# -------------------------------------------------------------------- closure


def _feasible_by_lsq(w_mat: np.ndarray, target: np.ndarray, lo: float, hi: float) -> tuple[bool, float]:
    """Bounded least squares: feasible iff min |W t - target| is ~0."""
    res = lsq_linear(w_mat, target, bounds=(lo, hi), method="bvls", tol=1e-12)
    resid = float(np.linalg.norm(w_mat @ res.x - target))
    return resid <= 1e-7 * max(1.0, np.linalg.norm(target)), resid


@pytest.mark.parametrize("side", [0, 1], ids=["left", "right"])
def test_home_pose_has_wrench_closure(side, config):
    platform = config.platforms[side]
    r, _, units = cable_vectors(platform.home, platform.anchors, platform.attachments)
    w_mat = wrench_matrix(r, units)
    res = closure_margin(w_mat)
    assert res.closed
    assert res.margin > 0.05
    assert res.margin <= 1.0
    assert res.sigma_min == pytest.approx(np.linalg.svd(w_mat, compute_uv=False)[-1], rel=1e-12)
    # Independent certificate of the margin: some t in [margin, 1] lies in null(W) ...
    ok, _ = _feasible_by_lsq(w_mat, np.zeros(6), res.margin * (1 - 1e-6), 1.0)
    assert ok
    # ... and none in [1.02 margin, 1].
    ok, resid = _feasible_by_lsq(w_mat, np.zeros(6), res.margin * 1.02, 1.0)
    assert not ok and resid > 1e-6


def test_closure_with_six_cables_is_not_closed(left):
    r, _, units = cable_vectors(left.home, left.anchors, left.attachments)
    w_mat = wrench_matrix(r, units)
    active = np.array([True] * 6 + [False] * 2)
    res = closure_margin(w_mat, active)
    assert not res.closed
    assert res.margin <= 0.0


def test_closure_all_cables_pulling_up_is_not_closed():
    """If every cable has a positive z component, sum t_i u_iz > 0 for t > 0:
    no positive tension balances, even though W has rank 6."""
    rng = np.random.default_rng(20)
    units = rng.normal(size=(8, 3))
    units[:, 2] = np.abs(units[:, 2]) + 0.2
    units /= np.linalg.norm(units, axis=1, keepdims=True)
    r = rng.normal(size=(8, 3)) * 0.2
    w_mat = wrench_matrix(r, units)
    assert np.linalg.matrix_rank(w_mat) == 6
    res = closure_margin(w_mat)
    assert not res.closed
    assert res.margin < 1e-6


def test_closure_rank_deficient_is_not_closed(left):
    """All cables through the platform origin (r = 0): no moments, rank 3."""
    r, _, units = cable_vectors(left.home, left.anchors, np.zeros((8, 3)))
    res = closure_margin(wrench_matrix(r, units))
    assert not res.closed
    assert res.sigma_min < 1e-9


def test_closure_removing_one_cable_of_seven_loses_closure_mask(left):
    """With 7 active cables the test runs the LP; result agrees with the certificate."""
    r, _, units = cable_vectors(left.home, left.anchors, left.attachments)
    w_mat = wrench_matrix(r, units)
    for k in range(8):
        active = np.ones(8, bool)
        active[k] = False
        res = closure_margin(w_mat, active)
        sub = w_mat[:, active]
        if res.closed:
            ok, _ = _feasible_by_lsq(sub, np.zeros(6), res.margin * (1 - 1e-6), 1.0)
            assert ok
        else:
            # No strictly positive null vector: even [1e-3, 1] is infeasible.
            ok, _ = _feasible_by_lsq(sub, np.zeros(6), 1e-3, 1.0)
            assert not ok


def test_wrench_feasible_agrees_with_bounded_least_squares(config, left):
    rng = np.random.default_rng(21)
    t_min, t_max = config.tension.min_n, config.tension.max_n
    cases = []
    for _ in range(6):
        pose = random_pose(rng, left.home)
        r, _, units = cable_vectors(pose, left.anchors, left.attachments)
        w_mat = wrench_matrix(r, units)
        cases.append((w_mat, w_mat @ rng.uniform(200, 1500, size=8), None, True))
        cases.append((w_mat, np.array([0.0, 0.0, 1e6, 0.0, 0.0, 0.0]), None, False))
        cases.append((w_mat, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1e5]), None, False))
        active = np.ones(8, bool)
        active[int(rng.integers(8))] = False
        cases.append((w_mat, w_mat[:, active] @ rng.uniform(200, 1500, size=7), active, True))
    for w_mat, target, active, expected in cases:
        got = wrench_feasible(w_mat, target, t_min, t_max, active)
        sub = w_mat if active is None else w_mat[:, active]
        independent, _ = _feasible_by_lsq(sub, target, t_min, t_max)
        assert got == independent == expected


# --------------------------------------------------------------- interference


def _line_distance_brute(pm1, n1, pm2, n2) -> float:
    def f(x):
        return float(np.sum((pm1 + x[0] * n1 - pm2 - x[1] * n2) ** 2))

    grid = np.linspace(-5.0, 5.0, 41)
    s, u = np.meshgrid(grid, grid, indexing="ij")
    pts = (pm1[None, None] + s[..., None] * n1) - (pm2[None, None] + u[..., None] * n2)
    d2 = np.sum(pts**2, axis=-1)
    i, j = np.unravel_index(np.argmin(d2), d2.shape)
    res = minimize(f, [grid[i], grid[j]], method="BFGS", options={"gtol": 1e-14})
    return float(np.sqrt(max(res.fun, 0.0)))


def test_common_perpendicular_closes_the_loop_and_is_minimal():
    rng = np.random.default_rng(30)
    for _ in range(60):
        pm1, pf1, pm2, pf2 = (rng.uniform(-1.5, 1.5, size=3) for _ in range(4))
        l_c1, l_c2, l_md = common_perpendicular(pm1, pf1, pm2, pf2)
        n1, n2 = unit(pf1 - pm1), unit(pf2 - pm2)
        n_md = unit(np.cross(n2, n1))
        np.testing.assert_allclose(pm1 + l_c1 * n1 + l_md * n_md, pm2 + l_c2 * n2, atol=1e-9)
        # The connecting vector is perpendicular to both cables.
        gap = pm2 + l_c2 * n2 - (pm1 + l_c1 * n1)
        assert abs(gap @ n1) < 1e-9 and abs(gap @ n2) < 1e-9
        assert abs(l_md) == pytest.approx(_line_distance_brute(pm1, n1, pm2, n2), abs=1e-7)


def test_common_perpendicular_sign_flips_when_cables_cross():
    # Cable 1 along x at z=0; cable 2 along y passing at height h.
    pm1, pf1 = np.array([-1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    results = []
    for h in (0.02, -0.02):
        pm2, pf2 = np.array([0.0, -1.0, h]), np.array([0.0, 1.0, h])
        l_c1, l_c2, l_md = common_perpendicular(pm1, pf1, pm2, pf2)
        assert l_c1 == pytest.approx(1.0, abs=1e-12)
        assert l_c2 == pytest.approx(1.0, abs=1e-12)
        assert abs(l_md) == pytest.approx(0.02, abs=1e-12)
        results.append(l_md)
    # n_md = unit(n2 x n1) = y x x = -z, so l_md = -h.
    assert results[0] == pytest.approx(-0.02, abs=1e-12)
    assert results[1] == pytest.approx(0.02, abs=1e-12)


@pytest.mark.parametrize("direction_sign", [1.0, -1.0], ids=["parallel", "antiparallel"])
def test_common_perpendicular_parallel_cables(direction_sign):
    rng = np.random.default_rng(31)
    for _ in range(20):
        pm1 = rng.uniform(-1, 1, size=3)
        n = unit(rng.normal(size=3))
        pf1 = pm1 + 2.0 * n
        offset = rng.uniform(-0.5, 0.5, size=3)
        pm2 = pm1 + offset + rng.uniform(-0.5, 0.5) * n
        pf2 = pm2 + direction_sign * 1.5 * n
        l_c1, l_c2, l_md = common_perpendicular(pm1, pf1, pm2, pf2)
        assert np.all(np.isfinite([l_c1, l_c2, l_md]))
        expected = np.linalg.norm(offset - (offset @ n) * n)
        assert l_md >= 0.0
        assert l_md == pytest.approx(expected, abs=1e-12)
        # The returned perpendicular goes through pm1 and meets cable 2 at l_c2.
        n2 = unit(pf2 - pm2)
        foot2 = pm2 + l_c2 * n2
        assert l_c1 == 0.0
        assert np.linalg.norm(foot2 - pm1) == pytest.approx(l_md, abs=1e-12)
        assert abs((foot2 - pm1) @ n) < 1e-12


def test_pair_distances_vectorised_matches_scalar():
    rng = np.random.default_rng(32)
    pts = [rng.uniform(-1, 1, size=(25, 3)) for _ in range(4)]
    pts[3][0] = pts[2][0] + (pts[1][0] - pts[0][0])  # one parallel pair in the batch
    l_c1, l_c2, l_md = pair_distances(*pts)
    for k in range(25):
        np.testing.assert_allclose(
            (l_c1[k], l_c2[k], l_md[k]), common_perpendicular(*(p[k] for p in pts)), atol=1e-12
        )


def test_cable_pairs_on_default_config(config):
    anchors = np.vstack([p.anchors for p in config.platforms])
    platform_of = np.array([0] * 8 + [1] * 8)
    pairs = CablePairs.build(anchors, platform_of)
    assert len(pairs) == 120
    assert int(np.sum(pairs.across)) == 64
    within = ~pairs.across
    assert int(np.sum(within & (pairs.first < 8) & (pairs.second < 8))) == 28
    assert int(np.sum(within & (pairs.first >= 8) & (pairs.second >= 8))) == 28
    # Across pairs join a left cable with a right one, each unordered pair once.
    assert np.all((pairs.first[pairs.across] < 8) & (pairs.second[pairs.across] >= 8))
    keys = {tuple(sorted(p)) for p in zip(pairs.first.tolist(), pairs.second.tolist())}
    assert len(keys) == 120
    assert all(i != j for i, j in keys)


def test_cable_pairs_skip_shared_anchor(config):
    anchors = np.vstack([p.anchors for p in config.platforms])
    anchors[9] = anchors[8]  # right cables 1 and 2 share an anchor
    pairs = CablePairs.build(anchors, np.array([0] * 8 + [1] * 8))
    assert len(pairs) == 119
    assert (8, 9) not in set(zip(pairs.first.tolist(), pairs.second.tolist()))


# ------------------------------------------------------------------------ gait


@pytest.mark.parametrize("offset, sign, side", [(0.0, 1.0, 0), (0.5, -1.0, 1)], ids=["left", "right"])
def test_gait_derivatives_consistent_with_finite_differences(offset, sign, side, config):
    platform = config.platforms[side]
    gait = GaitTrajectory(config.gait, platform.home, offset, sign, config.trial.duration_s)
    h = 1e-5
    stride = config.gait.stride_s
    times = [0.13, 0.5, 0.87, 1.3, 1.0 + 0.37 * stride, 2.71, 5.05]
    for t in times:
        d = gait.derivatives(t, 3)
        dp = gait.derivatives(t + h, 3)
        dm = gait.derivatives(t - h, 3)
        assert d.shape == (4, 6)
        for j in range(3):
            fd = (dp[j] - dm[j]) / (2 * h)
            scale = max(1.0, float(np.max(np.abs(d[j + 1]))))
            np.testing.assert_allclose(fd, d[j + 1], rtol=0, atol=1e-6 * scale, err_msg=f"t={t} row {j}")


def test_gait_starts_at_home_at_rest_and_moves_later(config, left):
    gait = GaitTrajectory(config.gait, left.home, 0.0, 1.0, config.trial.duration_s)
    d0 = gait.derivatives(0.0, 3)
    np.testing.assert_allclose(d0[0], left.home, atol=1e-15)
    np.testing.assert_allclose(d0[1], 0.0, atol=1e-15)
    np.testing.assert_allclose(d0[2], 0.0, atol=1e-15)
    # After the ramp the foot really walks: stance excursion ~ speed * stance time.
    stride = config.gait.stride_s
    ts = config.gait.ramp_s + np.linspace(0.0, stride, 400, endpoint=False)
    xs = np.array([gait.derivatives(t, 0)[0, 0] for t in ts])
    assert np.ptp(xs) == pytest.approx(config.gait.stance_excursion_m, rel=0.1)
    # Periodic after the ramp.
    t = config.gait.ramp_s + 0.3
    np.testing.assert_allclose(gait.derivatives(t, 3), gait.derivatives(t + stride, 3), atol=1e-9)


def test_gait_jerk_continuous_at_ramp_end(config, left):
    gait = GaitTrajectory(config.gait, left.home, 0.0, 1.0, config.trial.duration_s)
    T = config.gait.ramp_s
    before, after = gait.derivatives(T - 1e-9, 3)[3], gait.derivatives(T + 1e-9, 3)[3]
    np.testing.assert_allclose(before, after, atol=1e-3 * max(1.0, float(np.max(np.abs(after)))))
