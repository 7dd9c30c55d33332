"""The public numerical API takes what numpy users hand it: read-only arrays
(np.frombuffer), non-contiguous views, Fortran order and plain lists give the
very answer, bit for bit, of C-contiguous float arrays. The solvers' compiled
and C parts need contiguous writable buffers; the entry points convert once."""

from __future__ import annotations

import numpy as np
import pytest

from cdli_hil.control.otd import TensionDistributor
from cdli_hil.interference.ieta import ieta_coplanar, ieta_coplanar_batch, ieta_distance, ieta_distance_batch
from cdli_hil.kinematics.dkp import solve_dkp
from cdli_hil.kinematics.geometry import cable_vectors, wrench_matrix


def read_only(a):
    a = np.ascontiguousarray(a, dtype=float)
    return np.frombuffer(a.tobytes(), dtype=float).reshape(a.shape)


def strided(a):
    """The same values every other element of a wider array: a[:, ::2]-like views."""
    a = np.asarray(a, dtype=float)
    wide = np.zeros((*a.shape[:-1], 2 * a.shape[-1]))
    wide[..., ::2] = a
    return wide[..., ::2]


LAYOUTS = {"read_only": read_only, "strided": strided, "fortran": np.asfortranarray, "list": lambda a: np.asarray(a).tolist()}


@pytest.fixture(params=list(LAYOUTS), ids=list(LAYOUTS))
def layout(request):
    as_given = LAYOUTS[request.param]
    if request.param != "list":  # the layout must really be the one named
        probe = as_given(np.ones((3, 4)))
        assert not probe.flags.writeable or not probe.flags.c_contiguous
    return as_given


def _problem(left):
    r, lengths, units = cable_vectors(left.home + 0.01, left.anchors, left.attachments)
    return wrench_matrix(r, units), lengths


def test_tension_distributor_solve(left, config, layout):
    w_mat, _ = _problem(left)
    wrench, reference = np.array([10.0, -5.0, -300.0, 2.0, -1.0, 0.5]), np.full(8, config.tension.reference_n)
    lower, upper = np.full(8, config.tension.min_n), np.full(8, config.tension.max_n)

    def solve(f):
        otd = TensionDistributor(8, config.tension.min_n, config.tension.max_n, config.interference.elastic_penalty)
        return otd.solve(f(w_mat), f(wrench), f(reference), f(lower), f(upper))

    expected, got = solve(np.ascontiguousarray), solve(layout)
    assert expected.solved and np.array_equal(got.tensions, expected.tensions)
    assert (got.status, got.residual, got.iterations) == (expected.status, expected.residual, expected.iterations)


def test_solve_dkp(left, config, layout):
    _, lengths = _problem(left)
    start = left.home

    def solve(f):
        return solve_dkp(f(lengths), f(left.anchors), f(left.attachments), f(start), config.dkp.max_iterations,
                         config.dkp.step_tolerance, config.dkp.residual_limit_m)

    expected, got = solve(np.ascontiguousarray), solve(layout)
    assert expected.converged and np.array_equal(got.pose, expected.pose)
    assert (got.iterations, got.residual_rms_m) == (expected.iterations, expected.residual_rms_m)


def test_ieta_functions(layout):
    derivs = np.array([[0.01, -0.5, 0.2], [0.02, -0.3, -1.0]])
    # test_ieta's known meeting (10 steps), and the same pair moved apart along cable 1 (none)
    pm1, pm2 = np.array([[-1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]), np.array([[0.0, -1.0, 0.1], [0.0, -1.0, 0.1]])
    g1 = np.array([[[2.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]] * 2)
    g2 = np.array([[[0.0, 2.0, 0.0], [0.0, 0.0, -2.0], [0.0, 0.0, 0.0]]] * 2)
    fe = 100.0
    assert np.array_equal(ieta_distance_batch(layout(derivs), fe), ieta_distance_batch(derivs, fe))
    assert ieta_distance(layout(derivs[0]), fe) == ieta_distance(derivs[0], fe) is not None
    expected = ieta_coplanar_batch(pm1, g1, pm2, g2, fe)
    assert expected[0] == pytest.approx(10.0) and np.isnan(expected[1])
    assert np.array_equal(ieta_coplanar_batch(*map(layout, (pm1, g1, pm2, g2)), fe), expected, equal_nan=True)
    assert ieta_coplanar(*map(layout, (pm1[0], g1[0], pm2[0], g2[0])), fe) == ieta_coplanar(pm1[0], g1[0], pm2[0], g2[0], fe)
