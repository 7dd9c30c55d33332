"""IETA predictors (eqs 6-11) against brute-force searches over time."""

from __future__ import annotations

from math import factorial

import numpy as np
import pytest

from cdli_hil.interference.distances import inside_segments, pair_distances
from cdli_hil.interference.ieta import ieta_coplanar, ieta_coplanar_batch, ieta_distance, ieta_distance_batch

FE = 100.0


def _taylor(derivs, t):
    return sum(np.asarray(d) * t**j / factorial(j) for j, d in enumerate(derivs))


def _first_sign_change(ts, values, valid=None):
    """Brute force: the first grid time at which ``values`` changes sign."""
    valid = np.ones(len(ts), bool) if valid is None else valid
    change = (values[:-1] * values[1:] <= 0.0) & (values[:-1] != 0.0) & valid[1:]
    hits = np.flatnonzero(change)
    return ts[hits[0] + 1] if len(hits) else None


@pytest.mark.parametrize("seed", range(40))
def test_distance_root_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 5))
    derivs = rng.normal(0.0, 1.0, n) * np.array([0.02, 0.5, 5.0, 50.0])[:n]
    horizon, steps = 1.0, 200000
    ts = np.linspace(0.0, horizon, steps + 1)
    brute = _first_sign_change(ts, _taylor(derivs, ts))
    got = ieta_distance(derivs, FE)
    if brute is None:
        assert got is None or got / FE > horizon - horizon / steps
    else:
        assert got is not None
        assert abs(got / FE - brute) <= 2 * horizon / steps


def test_distance_known_quadratic():
    # L(t) = 0.01 - 0.5 t + 0 t^2 / 2 -> t = 0.02 s, 2 steps at 100 Hz.
    assert ieta_distance([0.01, -0.5, 0.0], FE) == pytest.approx(2.0)
    assert ieta_distance([0.01, 0.5, 0.0], FE) is None  # moving apart
    assert ieta_distance([0.0, 0.0, 0.0], FE) is None  # degenerate


def _random_pair(rng, order):
    """Two cables that pass near a common point, with random polynomial motion
    of their platform ends (anchors fixed): row j of g_i is the j-th derivative
    of the cable vector."""
    meet = rng.uniform(-0.5, 0.5, 3)
    pm1, pm2 = rng.uniform(-1.5, 1.5, 3), rng.uniform(-1.5, 1.5, 3)
    scale = np.array([[0.4], [4.0], [40.0]])[:order]
    g1 = np.vstack((2 * (meet + rng.normal(0, 0.03, 3) - pm1), rng.normal(0, 1, (order, 3)) * scale))
    g2 = np.vstack((2 * (meet + rng.normal(0, 0.03, 3) - pm2), rng.normal(0, 1, (order, 3)) * scale))
    return pm1, g1, pm2, g2


@pytest.mark.parametrize("order", [1, 2, 3])
def test_coplanar_matches_brute_force(order):
    """Brute force: the signed minimal distance (eq. 2) of the extrapolated cables
    on a fine time grid, its first sign change with both feet on the segments."""
    rng = np.random.default_rng(100 + order)
    horizon, steps = 0.1, 20000
    ts = np.linspace(0.0, horizon, steps + 1)
    found = 0
    for _ in range(60):
        pm1, g1, pm2, g2 = _random_pair(rng, order)
        v1 = _taylor(g1, ts[:, None])
        v2 = _taylor(g2, ts[:, None])
        p1, p2 = np.broadcast_to(pm1, v1.shape), np.broadcast_to(pm2, v2.shape)
        l1, l2, lmd = pair_distances(p1, p1 + v1, p2, p2 + v2)
        inside = inside_segments(l1, l2, np.linalg.norm(v1, axis=1), np.linalg.norm(v2, axis=1))
        brute = _first_sign_change(ts, lmd, inside)
        got = ieta_coplanar(pm1, g1, pm2, g2, FE)
        if brute is None:
            assert got is None or got / FE > horizon - 2 * horizon / steps, (got, pm1, g1, pm2, g2)
        else:
            found += 1
            assert got is not None, (pm1, g1, pm2, g2)
            assert abs(got / FE - brute) <= 2 * horizon / steps
    assert found >= 5  # the random cases do contain meetings


def test_coplanar_known_meeting():
    """Cable 1 along x at z = 0; cable 2 along y, descending at 1 m/s from z = 0.1:
    they meet at the middle of both after 0.1 s, 10 steps at 100 Hz."""
    pm1, g1 = np.array([-1.0, 0.0, 0.0]), np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    pm2, g2 = np.array([0.0, -1.0, 0.1]), np.array([[0.0, 2.0, 0.0], [0.0, 0.0, -2.0], [0.0, 0.0, 0.0]])
    # The platform end of cable 2 falls at 2 m/s and its anchor is fixed, so its
    # midpoint falls at 1 m/s: it reaches z = 0 at t = 0.1 s.
    assert ieta_coplanar(pm1, g1, pm2, g2, FE) == pytest.approx(10.0)
    # Moved sideways so the meeting point leaves cable 1's segment: no meeting.
    assert ieta_coplanar(pm1 + [3.0, 0.0, 0.0], g1, pm2, g2, FE) is None


def test_coplanar_degenerate_cases_do_not_fail():
    pm1 = np.zeros(3)
    g = np.array([[1.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.0]])
    # Parallel cables translating together: identically coplanar or never meeting.
    assert ieta_coplanar(pm1, g, pm1 + [0.0, 0.0, 0.1], g, FE) is None
    # The same cable twice (identically coplanar).
    assert ieta_coplanar(pm1, g, pm1, g, FE) is None
    # Zero-length derivatives.
    assert ieta_coplanar(pm1, np.zeros((3, 3)), pm1 + 1.0, np.zeros((3, 3)), FE) is None


def test_batches_match_one_pair_at_a_time():
    """The batch forms on a mix of pairs (different effective degrees, parallel
    and degenerate cables among them) give each pair's own answer."""
    rng = np.random.default_rng(7)
    pairs = [_random_pair(rng, 3) for _ in range(12)]
    pm1, g1, pm2, g2 = (np.array(x) for x in zip(*pairs))
    g1[3, 2:] = 0.0  # no acceleration or jerk: a lower degree
    g2[3, 2:] = 0.0
    g2[5] = g1[5]  # parallel cables translating together
    pm2[5] = pm1[5] + [0.0, 0.0, 0.1]
    g1[7], g2[7] = 0.0, 0.0  # zero-length derivatives
    for contact in (0.0, 0.005):
        batch = ieta_coplanar_batch(pm1, g1, pm2, g2, FE, contact_distance=contact)
        single = [ieta_coplanar(*pair, FE, contact_distance=contact) for pair in zip(pm1, g1, pm2, g2)]
        np.testing.assert_allclose(batch, [np.nan if s is None else s for s in single], rtol=1e-12)
    derivs = rng.normal(0.0, 1.0, (20, 3)) * [0.02, 0.5, 5.0]
    derivs[4, 2] = 0.0  # linear
    derivs[9] = 0.0  # identically zero
    single = [ieta_distance(d, FE) for d in derivs]
    np.testing.assert_array_equal(ieta_distance_batch(derivs, FE), [np.nan if s is None else s for s in single])


def test_first_root_matches_numpy_roots_up_to_degree_six():
    """The compiled root finder against the companion-matrix eigenvalues of
    np.roots: the smallest real positive root of random polynomials of degree
    1 to 6 (sizes spread over decades), as eq. (6) takes it."""
    rng = np.random.default_rng(11)
    checked = 0
    for degree in range(1, 7):
        coef = rng.normal(0.0, 1.0, (3000, degree + 1)) * 10.0 ** rng.uniform(-2, 2, (3000, degree + 1))
        derivs = coef * np.array([factorial(j) for j in range(degree + 1)])
        got = ieta_distance_batch(derivs, 1.0)
        for c, g in zip(coef, got):
            r = np.roots(c[::-1])
            r = r[(np.abs(r.imag) <= 1e-9 * (1 + np.abs(r.real))) & (r.real > 0)].real
            if len(r) == 0:
                assert np.isnan(g)
                continue
            assert g == pytest.approx(r.min(), rel=1e-7)
            checked += 1
    assert checked > 5000


def _moving_estimates(home_poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(P, 4, 6): each platform at its home, moving with random velocity,
    acceleration and jerk of a walking foot's size."""
    scale = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])
    est = np.zeros((len(home_poses), 4, 6))
    est[:, 0] = home_poses
    for j, size in enumerate((1.0, 10.0, 100.0), start=1):
        est[:, j] = rng.normal(0.0, size, (len(home_poses), 6)) * scale
    return est


def test_attachment_point_derivatives_are_those_of_the_moving_platform(left):
    """Eq. (9)'s inputs: the derivatives of P_pf(t) = p(t) + R(r(t)) b along the
    Taylor motion of the pose, against central differences of the points."""
    from cdli_hil.kinematics.geometry import attachment_derivatives, attachment_points

    est = _moving_estimates(left.home[None], np.random.default_rng(5))[0]
    got = attachment_derivatives(est, left.attachments)
    h = 1e-3
    points = np.array([attachment_points(_taylor(est, k * h), left.attachments) for k in range(-3, 4)])
    central = [points[3], (points[4] - points[2]) / (2 * h), (points[4] - 2 * points[3] + points[2]) / h**2,
               (points[5] - 2 * points[4] + 2 * points[2] - points[1]) / (2 * h**3)]
    for j, reference in enumerate(central):
        scale = np.abs(reference).max()
        np.testing.assert_allclose(got[j], reference, atol=2e-3 * scale, err_msg=f"derivative {j}")


def test_the_cycles_ieta_is_the_batch_predictors_on_the_extrapolated_cables(config):
    """The cycle's IETA predictors give, pair by pair, what eq. (6)'s and eq.
    (11)'s batch functions give on the cable vectors' derivatives of eq. (9)."""
    from cdli_hil.control.estimation import ORDER
    from cdli_hil.interference.predictors import Cables, IetaStage
    from cdli_hil.kinematics.geometry import attachment_derivatives

    cables = Cables.of(config)
    stage = IetaStage(config, cables, ORDER)
    est = _moving_estimates(np.array([p.home for p in config.platforms]), np.random.default_rng(11))
    pairs = np.arange(0, len(cables.pairs), 7)
    steps = stage.all_methods(pairs, est)

    d = attachment_derivatives(est, cables.attachments)  # (P, 4, 8, 3)
    g = d.transpose(0, 2, 1, 3).reshape(len(cables.anchors), 4, 3)
    g[:, 0] -= cables.anchors
    i, j = cables.pairs.first[pairs], cables.pairs.second[pairs]
    eps_e, fe = config.interference.eps_e_m, config.control.rate_hz
    for column, order in ((1, 2), (2, 3)):
        expected = ieta_coplanar_batch(cables.anchors[i], g[i], cables.anchors[j], g[j], fe, contact_distance=eps_e,
                                       orders=np.full(len(pairs), order))
        np.testing.assert_array_equal(steps[:, column], expected)
    assert np.isfinite(steps).any()  # some pairs meet within the time the roots are sought
    # Eq. (6): L_md and its derivatives fitted over +-2 ms of the extrapolated cables.
    fit = stage.distance.fit
    for row, (a, b) in enumerate(zip(i, j)):
        nodes = len(fit.taus)
        ends_a = cables.anchors[a] + fit.extrapolate @ g[a, :3]  # the cables' platform ends at the fit's instants
        ends_b = cables.anchors[b] + fit.extrapolate @ g[b, :3]
        l_md = pair_distances(np.tile(cables.anchors[a], (nodes, 1)), ends_a, np.tile(cables.anchors[b], (nodes, 1)),
                              ends_b)[2]
        coefficients = fit.fit @ l_md
        coefficients[0] -= np.sign(coefficients[0]) * eps_e
        expected = ieta_distance_batch(coefficients[None], fe)[0]
        np.testing.assert_allclose(steps[row, 0], expected, rtol=1e-9, equal_nan=True)
