"""Parametric effectiveness (paper section 3.1): the formula, its invariants and a brute force.

PE = sqrt(g^T J (J^T W J)^+ J^T g / g^T W^-1 g): checked against its
definition (the best first-order improvement over random designs of equal
RMS displacement never exceeds it and approaches it), and for the cases with
known answers: a spanning J gives 1, one column gives |cos|, J -> J A
changes nothing, weights enter as the RMS norm's weights.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxmorph  # noqa: F401  (float64)
from jaxmorph.design import parametric_effectiveness

N_NODES, DIM = 12, 2


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(7)
    J = rng.normal(size=(N_NODES * DIM, 3))
    g = rng.normal(size=(N_NODES, DIM))
    w = rng.uniform(0.2, 3.0, size=N_NODES)
    return J, g, w


def _brute_force(J, g, w, samples, rng):
    """max over random db of the improvement -g.dx, dx = J db normalised to unit W-norm,
    divided by the free-node maximum |W^-1/2 g|."""
    wf = np.repeat(w, DIM)
    gf = g.reshape(-1)
    db = rng.normal(size=(J.shape[1], samples))
    dx = J @ db
    dx /= np.sqrt(np.sum(wf[:, None] * dx**2, axis=0))
    best = np.max(np.abs(gf @ dx))  # +db and -db are both designs
    return best / np.sqrt(np.sum(gf**2 / wf))


def test_spanning_parameterization_gives_one(problem):
    _, g, w = problem
    n = N_NODES * DIM
    assert float(parametric_effectiveness(np.eye(n), g)) == pytest.approx(1.0, abs=1e-14)
    A = np.random.default_rng(1).normal(size=(n, n))  # invertible (almost surely)
    assert float(parametric_effectiveness(A, g, w)) == pytest.approx(1.0, abs=1e-12)


def test_single_column_is_cosine(problem):
    J, g, _ = problem
    j = J[:, :1]
    cos = abs(j[:, 0] @ g.ravel()) / (np.linalg.norm(j) * np.linalg.norm(g))
    assert float(parametric_effectiveness(j, g)) == pytest.approx(cos, rel=1e-13)
    # parallel and orthogonal columns
    assert float(parametric_effectiveness(-3.0 * g.reshape(-1, 1), g)) == pytest.approx(1.0, abs=1e-14)
    ortho = np.zeros(N_NODES * DIM)
    ortho[0], ortho[1] = g.ravel()[1], -g.ravel()[0]
    assert float(parametric_effectiveness(ortho[:, None], g)) == pytest.approx(0.0, abs=1e-14)


def test_reparameterization_invariance(problem):
    J, g, w = problem
    A = np.array([[2.0, 1.0, 0.0], [0.0, 1.0, -3.0], [1.0, 0.0, 1.0]])
    pe = float(parametric_effectiveness(J, g, w))
    assert float(parametric_effectiveness(J @ A, g, w)) == pytest.approx(pe, rel=1e-12)
    # rank-deficient: a duplicated (and a zero) column changes nothing
    Jd = np.concatenate([J, J[:, :1] * 2.0, np.zeros((J.shape[0], 1))], axis=1)
    assert float(parametric_effectiveness(Jd, g, w)) == pytest.approx(pe, rel=1e-12)


def test_brute_force_never_exceeds_and_approaches(problem):
    J, g, w = problem
    rng = np.random.default_rng(3)
    pe = float(parametric_effectiveness(J, g, w))
    best = _brute_force(J, g, w, 200_000, rng)
    assert 0.0 < pe < 1.0
    assert best <= pe * (1 + 1e-12)
    assert best >= pe * (1 - 1e-3)  # 3 DoFs: random directions come close
    print(f"\nPE {pe:.6f}, brute force over 2e5 designs {best:.6f} (ratio {best / pe:.6f})")


def test_weights_are_the_rms_norm_weights(problem):
    J, g, w = problem
    pe_w = float(parametric_effectiveness(J, g, w))
    pe_1 = float(parametric_effectiveness(J, g))
    assert abs(pe_w - pe_1) > 1e-3  # the weights matter ...
    # ... as the closed form with W = diag(w) repeated per coordinate
    W = np.diag(np.repeat(w, DIM))
    gf = g.ravel()
    num = gf @ J @ np.linalg.solve(J.T @ W @ J, J.T @ gf)
    den = gf @ np.linalg.solve(W, gf)
    assert pe_w == pytest.approx(np.sqrt(num / den), rel=1e-12)
    # per-row weights equal to the repeated per-node ones; a common scale cancels
    assert float(parametric_effectiveness(J, g, np.repeat(w, DIM))) == pytest.approx(pe_w, rel=1e-13)
    assert float(parametric_effectiveness(J, g, 7.5 * w)) == pytest.approx(pe_w, rel=1e-13)
    # the brute force uses the same weights
    assert _brute_force(J, g, w, 50_000, np.random.default_rng(5)) <= pe_w * (1 + 1e-12)


def test_shapes_jit_and_zero_gradient(problem):
    J, g, w = problem
    pe = float(parametric_effectiveness(J, g, w))
    J3 = J.reshape(N_NODES, DIM, -1)
    assert float(parametric_effectiveness(J3, g, w)) == pytest.approx(pe, rel=1e-14)
    assert float(parametric_effectiveness(J3, g.ravel(), w)) == pytest.approx(pe, rel=1e-14)
    assert float(parametric_effectiveness(J, g.ravel(), w)) == pytest.approx(pe, rel=1e-14)
    assert float(jax.jit(parametric_effectiveness)(J, g, w)) == pytest.approx(pe, rel=1e-14)
    assert float(parametric_effectiveness(J, np.zeros_like(g))) == 0.0
    assert float(parametric_effectiveness(np.zeros_like(J), g)) == 0.0
    assert parametric_effectiveness(jnp.asarray(J), g).dtype == jnp.float64


@pytest.mark.parametrize(
    "J, g, w, match",
    [
        (np.ones((24,)), np.ones((12, 2)), None, "J must have shape"),
        (np.ones((24, 3)), np.ones((12, 3)), None, "g of shape"),
        (np.ones((24, 3)), np.ones((23,)), None, "g has 23 entries"),
        (np.ones((12, 2, 3)), np.ones((12, 3)), None, "g must have shape"),
        (np.ones((24, 0)), np.ones((12, 2)), None, "no columns"),
        (np.ones((24, 3)), np.ones((12, 2)), np.ones(5), "weights must have one entry"),
        (np.ones((24, 3)), np.ones((12, 2)), np.ones((12, 1)), "1-D array"),
        (np.ones((24, 3)), np.ones((12, 2)), -np.ones(12), "positive"),
    ],
)
def test_shape_errors(J, g, w, match):
    with pytest.raises(ValueError, match=match):
        parametric_effectiveness(J, g, w)
