"""The closed-form wrench-set feasibility test (Fig. 3, step 1) against the LP
it replaced: one HiGHS linprog over k block-diagonal copies of W."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import linprog

from cdli_hil.kinematics.geometry import cable_vectors, wrench_matrix
from cdli_hil.kinematics.workspace import wrench_set_feasible


def _reference(w, targets, t_min, t_max, active):
    """The former formulation, kept here only as the reference."""
    w = w[:, active]
    k, m = len(targets), w.shape[1]
    res = linprog(np.zeros(k * m), A_eq=sp.block_diag([w] * k, format="csc"), b_eq=np.asarray(targets).ravel(),
                  bounds=[(t_min, t_max)] * (k * m), method="highs")
    return res.status == 0


def _cases(config, seed, count):
    """Wrench matrices of random poses of both platforms, 0-2 cables released,
    each cross-polytope of the management (+-100 N, +-10 Nm) around a wrench
    that the active cables balance with tensions in or just outside the box."""
    i = config.interference
    margin = np.r_[i.release_margin_force_n, [i.release_margin_moment_nm] * 3]
    t_min, t_max = config.tension.min_n, config.tension.max_n
    rng = np.random.default_rng(seed)
    for _ in range(count):
        platform = config.platforms[int(rng.integers(2))]
        pose = platform.home + rng.uniform([-0.3, -0.05, -0.08, -0.15, -0.15, -0.15], [0.3, 0.05, 0.08, 0.15, 0.15, 0.15])
        w = wrench_matrix(*cable_vectors(pose, platform.anchors, platform.attachments)[::2])
        active = np.ones(8, bool)
        active[rng.choice(8, size=int(rng.integers(0, 3)), replace=False)] = False
        tensions = rng.uniform(t_min - 150.0, t_max + 150.0, active.sum()) * rng.uniform(0.05, 1.0)
        centre = w[:, active] @ tensions
        yield w, centre + np.vstack((np.diag(margin), -np.diag(margin))), active


@pytest.mark.parametrize("seed", range(4))
def test_closed_form_agrees_with_the_block_diagonal_lp(seed, config):
    t_min, t_max = config.tension.min_n, config.tension.max_n
    verdicts = []
    for w, targets, active in _cases(config, seed, 60):
        got = wrench_set_feasible(w, targets, t_min, t_max, active)
        assert got == _reference(w, targets, t_min, t_max, active)
        verdicts.append(got)
    assert 0 < sum(verdicts) < len(verdicts)  # both outcomes are exercised


def test_single_wrenches_near_the_boundary(config):
    """Targets pushed along a ray from a feasible wrench until the LP's answer
    flips: the closed form follows it on both sides of the boundary."""
    t_min, t_max = config.tension.min_n, config.tension.max_n
    rng = np.random.default_rng(7)
    platform = config.platforms[0]
    w = wrench_matrix(*cable_vectors(platform.home, platform.anchors, platform.attachments)[::2])
    active = np.ones(8, bool)
    active[2] = False
    inside = w[:, active] @ np.full(7, 0.5 * (t_min + t_max))
    for _ in range(10):
        direction = rng.normal(size=6)
        direction /= np.linalg.norm(direction)
        scales = np.linspace(0.0, 5000.0, 41)
        got = [wrench_set_feasible(w, (inside + s * direction)[None], t_min, t_max, active) for s in scales]
        ref = [_reference(w, (inside + s * direction)[None], t_min, t_max, active) for s in scales]
        assert got == ref
        assert got[0] and not got[-1]


def test_rank_deficient_and_redundant_cases_use_the_lp(config):
    t_min, t_max = config.tension.min_n, config.tension.max_n
    platform = config.platforms[0]
    w = wrench_matrix(*cable_vectors(platform.home, platform.anchors, platform.attachments)[::2])
    targets = w @ np.full((8, 3), 500.0)
    targets = targets.T + np.array([[0.0] * 6, [50.0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 5.0]])
    everything = np.ones(8, bool)  # two redundant cables
    assert wrench_set_feasible(w, targets, t_min, t_max, everything) == _reference(w, targets, t_min, t_max, everything)
    flat = w.copy()
    flat[5] = 0.0  # no cable makes a moment about z: rank 5
    seven = np.arange(8) < 7
    on_range = flat[:, seven] @ np.full(7, 500.0)
    off_range = on_range + np.array([0, 0, 0, 0, 0, 1e-3])
    assert wrench_set_feasible(flat, on_range[None], t_min, t_max, seven)
    assert not wrench_set_feasible(flat, off_range[None], t_min, t_max, seven)
