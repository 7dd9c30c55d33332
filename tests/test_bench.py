"""The bench's comparison implementations (cdli_hil/baselines.py) and its report.

Correctness only: the figures are the bench's to print, never asserted here
(the machine is shared and timings are noisy).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from cdli_hil.cli import main
from cdli_hil.control.otd import TensionDistributor
from cdli_hil.harness.baselines import (
    QuadprogDistributor,
    SlsqpDistributor,
    dkp_least_squares,
    pair_check_loop,
    pott_closed_form,
)
from cdli_hil.harness.bench import CABLE_COUNTS, IETA_PAIRS, scaled_geometry
from cdli_hil.interference.distances import CablePairs, pair_distances
from cdli_hil.kinematics.dkp import solve_dkp
from cdli_hil.kinematics.geometry import angular_velocity_map, attachment_points, cable_vectors, wrench_matrix
from cdli_hil.kinematics.workspace import closure_margin


def _weight(config) -> np.ndarray:
    """The wrench that holds the platform up against gravity."""
    return np.array([0.0, 0.0, config.body.mass_kg * 9.81, 0.0, 0.0, 0.0])


def random_case(config, rng: np.random.Generator, spread: float = 1.0):
    """W at a pose around the left platform's home and a wrench around its weight."""
    left = config.platforms[0]
    pose = left.home + rng.uniform(-1, 1, 6) * np.array([0.3, 0.05, 0.08, 0.15, 0.15, 0.15])
    r, _, units = cable_vectors(pose, left.anchors, left.attachments)
    wrench = _weight(config) + spread * rng.normal(0.0, 1.0, 6) * np.array([300.0, 100.0, 600.0, 30.0, 60.0, 20.0])
    return wrench_matrix(r, units), wrench


def test_pott_closed_form_meets_equilibrium_and_bounds(config, left):
    gravity = _weight(config)
    t_min, t_max = config.tension.min_n, config.tension.max_n
    w_mat = wrench_matrix(*cable_vectors(left.home, left.anchors, left.attachments)[::2])
    lower, upper = np.full(8, t_min), np.full(8, t_max)
    res = pott_closed_form(w_mat, gravity, lower, upper)
    assert res.solved and res.fixed == 0
    np.testing.assert_allclose(w_mat @ res.tensions, gravity, atol=1e-9)
    assert np.all(res.tensions >= lower) and np.all(res.tensions <= upper)
    # Pott's convention A f + w = 0 with A = W and the applied wrench w = -gravity
    assert np.linalg.norm(w_mat @ res.tensions + (-gravity)) < 1e-9


def test_pott_improved_fixes_cables_and_stays_feasible(config):
    """Narrow bounds: the plain closed form leaves them, the improved one fixes
    cables at a bound and still balances the wrench within the bounds."""
    rng = np.random.default_rng(3)
    lower, upper = np.full(8, config.tension.min_n), np.full(8, 400.0)
    improved_only = 0
    for _ in range(300):
        w_mat, wrench = random_case(config, rng, 0.3)
        plain = pott_closed_form(w_mat, wrench, lower, upper, improved=False)
        better = pott_closed_form(w_mat, wrench, lower, upper)
        if plain.solved:
            assert better.solved and better.fixed == 0
            np.testing.assert_allclose(better.tensions, plain.tensions)
        if better.solved:
            np.testing.assert_allclose(w_mat @ better.tensions, wrench, atol=1e-8)
            assert np.all(better.tensions >= lower - 1e-6) and np.all(better.tensions <= upper + 1e-6)
            improved_only += not plain.solved
        else:
            assert better.fixed >= 1
    assert improved_only >= 5


def test_pott_agrees_with_the_qp_when_the_objective_coincides(config):
    """With t_ref = t_m the QP minimises Pott's objective |t - t_m|^2: where no
    cable was fixed Pott's point is its optimum; where some were, Pott's point
    is feasible for the QP, so the QP's optimum is no worse."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    rng = np.random.default_rng(7)
    otd = TensionDistributor(8, t_min, t_max)
    unfixed = fixed = 0
    for _ in range(200):
        w_mat, wrench = random_case(config, rng, 0.5)
        lower = np.full(8, t_min) + rng.uniform(0, 100, 8)
        upper = np.full(8, 900.0) + rng.uniform(0, 600, 8)
        mean = 0.5 * (lower + upper)
        pott = pott_closed_form(w_mat, wrench, lower, upper)
        qp = otd.solve(w_mat, wrench, mean, lower, upper)
        if pott.solved:
            assert qp.solved  # Pott's point is feasible
        if pott.solved and pott.fixed == 0:
            np.testing.assert_allclose(pott.tensions, qp.tensions, atol=1e-5)
            unfixed += 1
        elif pott.solved:
            assert np.sum((qp.tensions - mean) ** 2) <= np.sum((pott.tensions - mean) ** 2) + 1e-6
            fixed += 1
    assert unfixed >= 50 and fixed >= 5


def test_slsqp_and_quadprog_solve_the_otd_problem(config):
    t_min, t_max = config.tension.min_n, config.tension.max_n
    rng = np.random.default_rng(11)
    otd, slsqp, qp = (TensionDistributor(8, t_min, t_max), SlsqpDistributor(8, t_min, t_max),
                      QuadprogDistributor(8, t_min, t_max))
    reference = np.full(8, config.tension.reference_n)
    compared = 0
    for _ in range(60):
        w_mat, wrench = random_case(config, rng)
        a, b, c = (solver.solve(w_mat, wrench, reference) for solver in (otd, slsqp, qp))
        assert a.solved == b.solved == c.solved
        if a.solved:
            np.testing.assert_allclose(b.tensions, a.tensions, atol=1e-4)
            np.testing.assert_allclose(c.tensions, a.tensions, atol=1e-6)
            assert b.residual < 1e-6 and c.residual < 1e-6
            compared += 1
        else:
            assert c.residual == np.inf and not np.isfinite(c.tensions).any()
    assert compared >= 30


def test_least_squares_jacobian_and_optimum(config, left):
    rng = np.random.default_rng(5)
    pose = left.home + rng.uniform(-1, 1, 6) * np.array([0.2, 0.04, 0.05, 0.1, 0.1, 0.1])
    resolution = config.firmware.encoder_resolution_m
    lengths = np.round(cable_vectors(pose, left.anchors, left.attachments)[1] / resolution) * resolution
    start = pose + rng.uniform(-1, 1, 6) * 2e-3
    project = solve_dkp(lengths, left.anchors, left.attachments, start, 30, 1e-7, 1e-4)
    assert project.converged
    for method in ("lm", "trf"):
        res = dkp_least_squares(lengths, left.anchors, left.attachments, start, method)
        assert res.converged
        np.testing.assert_allclose(res.pose, project.pose, atol=1e-7)
        assert res.residual_rms_m == pytest.approx(project.residual_rms_m, abs=1e-10)
    # the adapter's analytic Jacobian against finite differences
    r, _, units = cable_vectors(pose, left.anchors, left.attachments)
    analytic = -wrench_matrix(r, units).T
    analytic[:, 3:] = analytic[:, 3:] @ angular_velocity_map(pose[3:])
    numeric = np.array([approx_fprime(pose, lambda x, i=i: cable_vectors(x, left.anchors, left.attachments)[1][i], 1e-7)
                        for i in range(8)])
    np.testing.assert_allclose(analytic, numeric, atol=1e-5)


def test_loop_and_vectorised_pair_checks_agree(config):
    rng = np.random.default_rng(2)
    anchors = np.vstack([p.anchors for p in config.platforms])
    pairs = CablePairs.build(anchors, np.repeat([0, 1], 8))
    i, j = pairs.first, pairs.second
    for _ in range(5):
        poses = [p.home + rng.uniform(-1, 1, 6) * np.array([0.3, 0.05, 0.08, 0.15, 0.15, 0.15]) for p in config.platforms]
        points = np.vstack([attachment_points(pose, p.attachments) for pose, p in zip(poses, config.platforms)])
        fast = pair_distances(anchors[i], points[i], anchors[j], points[j])
        slow = pair_check_loop(anchors, points, i, j)
        for a, b in zip(fast, slow):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        # and eq. (2) solved independently: L_c1 n_c1 + L_md n_md - L_c2 n_c2 = P_m2 - P_m1
        for k in range(0, len(pairs), 17):
            n1 = points[i[k]] - anchors[i[k]]
            n2 = points[j[k]] - anchors[j[k]]
            n1, n2 = n1 / np.linalg.norm(n1), n2 / np.linalg.norm(n2)
            n_md = np.cross(n2, n1)
            n_md /= np.linalg.norm(n_md)
            solution = np.linalg.solve(np.column_stack((n1, n_md, -n2)), anchors[j[k]] - anchors[i[k]])
            np.testing.assert_allclose([slow[0][k], slow[2][k], slow[1][k]], solution, atol=1e-10)


@pytest.mark.parametrize("cables", CABLE_COUNTS)
def test_scaled_geometries_keep_the_default_and_closure(cables, config):
    rng = np.random.default_rng(cables)
    for platform in config.platforms:
        anchors, attachments = scaled_geometry(platform, cables, rng)
        assert anchors.shape == attachments.shape == (cables, 3)
        np.testing.assert_array_equal(anchors[:8], platform.anchors)
        for points, default in ((anchors, platform.anchors), (attachments, platform.attachments)):
            assert np.all(points >= default.min(axis=0)) and np.all(points <= default.max(axis=0))
        w_mat = wrench_matrix(*cable_vectors(platform.home, anchors, attachments)[::2])
        assert closure_margin(w_mat).closed


def test_bench_json_has_the_baselines(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--cycles", "8", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "OTD on the controller's states" in printed and "targets" in printed
    result = json.loads(out.read_text())
    b = result["baselines"]
    assert set(b["otd"]["methods"]) == {"project", "osqp", "quadprog", "slsqp", "pott"}
    project = b["otd"]["methods"]["project"]
    assert {"p50_us", "p99_us", "solved_share", "worst_equilibrium_error_n"} <= set(project)
    assert project["max_tension_difference_to_quadprog_n"] < 1e-6  # both exact
    assert all(c["otd_per_platform"]["p50_us"] > 0 for c in b["cycle"].values())
    assert result["cycle"]["p99_us"] > 0 and all(s["x_realtime"] > 0 for s in result["simulation"].values())
    assert set(b["dkp"]["methods"]) == {"project", "lm", "trf"}
    assert set(b["cables"]) == {str(n) for n in CABLE_COUNTS}
    assert set(b["ieta"]) == {str(n) for n in IETA_PAIRS}
    assert set(b["cycle"]) == {"100", "1000"}
    assert b["interference"]["pairs"] == 120 and b["interference"]["max_difference_m"] < 1e-9  # round-off of two arithmetics
    assert b["ratios"] and all(r[k] > 0 and np.isfinite(r[k]) for r in b["ratios"].values() for k in ("p50", "p99"))
    for name in ("slsqp_over_project", "pott_over_project", "osqp_over_project", "quadprog_over_project"):
        assert f"otd_{name}" in b["ratios"]
    assert set(b["targets"]) == {"otd_10x_slsqp", "otd_p99_under_60us", "dkp_10x_least_squares", "cycle_p99_under_500us"}
    sim = result["simulation"]
    assert set(sim) == {"100", "1000"} and "simulator thread" in printed and "hand-over" in printed
    assert "one CPU" in printed and "any CPU" in printed
    for s in sim.values():
        # one thread's CPU time cannot exceed the wall time it ran in, nor the process's
        assert 0 < s["controller_update_us"] and 0 < s["controller_thread_us"] <= 1.01 * s["wall_us_per_cycle"]
        assert 0 < s["simulator_thread_us"] <= 1.01 * s["wall_us_per_cycle"] and s["other_threads_us"] >= -1.0
        assert s["met"] == (s["x_realtime"] >= s["target_x"])
        assert s["any_cpu"]["x_realtime"] > 0
        assert s["one_cpu_speedup"] == pytest.approx(s["any_cpu"]["wall_us_per_cycle"] / s["wall_us_per_cycle"])
    # the same poses for every DKP solver, all at the least-squares optimum
    dkp = b["dkp"]["methods"]
    assert all(m["converged_share"] == 1.0 for m in dkp.values())
    assert all(m["max_rms_difference_to_project_m"] < 1e-9 for m in dkp.values())


def test_soak_samples_the_resident_size_along_the_run(config):
    from cdli_hil.harness.bench import format_soak, soak

    result = soak(config, 0.02, samples=4)
    assert result["cycles"] == 120 and result["safety_state"] == "ok"
    assert [c for c, _ in result["resident_mib"]] == [30, 60, 90, 120]
    assert result["start_mib"] > 0 and result["max_mib"] >= result["end_mib"]
    assert "MiB at the end" in format_soak(result)


def test_quadprog_solves_pinned_cables(config):
    """A released cable pinned at the minimum (lower == upper): quadprog's
    reference solves it, as the project's OTD does."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    rng = np.random.default_rng(17)
    otd, qp = TensionDistributor(8, t_min, t_max), QuadprogDistributor(8, t_min, t_max)
    reference = np.full(8, config.tension.reference_n)
    for _ in range(20):
        w_mat, _ = random_case(config, rng)
        t0 = rng.uniform(100.0, 1500.0, 8)
        t0[5] = t_min
        lower, upper = np.full(8, t_min), np.full(8, t_max)
        upper[5] = t_min
        a, b = otd.solve(w_mat, w_mat @ t0, reference, lower, upper), qp.solve(w_mat, w_mat @ t0, reference, lower, upper)
        assert a.solved and b.solved
        np.testing.assert_allclose(b.tensions, a.tensions, atol=1e-6)
