"""The fast paths behind `Parameterization.jacobian` (issue #9's benchmark), against plain autodiff.

* `ProjectedGrid.linear_operator`: the grid update at fixed parameters as
  one sparse matrix; checked against `ProjectedGrid.update` on a morphed,
  G0-repaired wing (joint nodes between its four faces);
* ``jacobian(b, "surface_nodes")`` composed as L . dP/db, against
  ``jax.jacfwd`` of the whole pipeline (the general path) on the same wing,
  and against central differences on two DoFs;
* the G0 repair's forward rules (`_kernel_sum`, `_spread_weights`), against
  JAX's own differentiation of the direct formulas on small random data.

The central-difference test of every model's Jacobian is in
test_parameterization.py; this file reuses its wing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_parameterization import _BUILDERS, _MODELS

from jaxmorph.repair._g0_kernels import _PHI, _kernel_sum, _spread_weights, _squared_distances


@pytest.fixture(scope="module")
def wing():
    # the same wing as test_parameterization.py (built once when both files run in one session)
    if "wing" not in _MODELS:
        _MODELS["wing"] = _BUILDERS["wing"]()
    return _MODELS["wing"].param, _MODELS["wing"].b


def test_linear_operator_reproduces_the_update(wing):
    param, b = wing
    grid = param.surface_grid
    assert grid.joint.sum() > 20  # nodes on the wing's edges: the joint mean and the spread are used
    brep = param.brep(b)
    P = np.concatenate([np.asarray(f.surface.control_points).reshape(-1, 3) for f in brep.faces])
    L = grid.linear_operator()
    assert L.shape == (grid.n_nodes, P.shape[0])
    x = np.asarray(grid.update(brep, adapt=()))
    assert np.abs(L @ P - x).max() <= 1e-13 * float(np.linalg.norm(np.ptp(grid.nodes, axis=0)))
    assert grid.linear_operator() is L  # assembled once


def test_fast_jacobian_matches_jacfwd_and_differences(wing):
    param, b = wing
    assert param._grid_is_linear()
    J = np.asarray(param.jacobian(b))
    general = jax.jit(jax.jacfwd(lambda x: param._output(param._stages, x, "surface_nodes")))
    J0 = np.asarray(general(b))
    assert J.shape == J0.shape == param.surface_grid.nodes.shape + (param.size,)
    scale = np.abs(J0).reshape(-1, param.size).max(axis=0)
    assert np.all(scale > 1e-4)
    assert np.max(np.abs(J - J0).reshape(-1, param.size).max(axis=0) / scale) <= 1e-12
    h = 1e-4
    for k in (0, 5):
        e = h * np.eye(param.size)[k]
        fd = (np.asarray(param.surface_nodes(b + e)) - np.asarray(param.surface_nodes(b - e))) / (2 * h)
        assert np.abs(J[..., k] - fd).max() <= 1e-6 * np.abs(fd).max()


def test_g0_forward_rules_match_autodiff():
    rng = np.random.default_rng(3)
    x, c = jnp.asarray(rng.uniform(size=(7, 3))), jnp.asarray(rng.uniform(size=(5, 3)))
    w, sigma = jnp.asarray(rng.normal(size=(5, 3))), jnp.asarray(0.9)
    mask = jnp.asarray([1.0, 1.0, 1.0, 1.0, 0.0])  # one padding point, as in a bucket
    dG = jnp.asarray(rng.normal(size=(5, 3))) * mask[:, None]

    def direct_sum(x, c, w, s):
        return _PHI(_squared_distances(x, c), s) @ w

    def direct_weights(xg, s, dg):
        both = mask[:, None] * mask[None, :]
        A = jnp.where(both > 0, _PHI(_squared_distances(xg, xg), s), jnp.eye(5)) + 1e-12 * jnp.eye(5)
        return jnp.linalg.solve(A, dg)

    tangents = [jnp.asarray(rng.normal(size=a.shape)) for a in (x, c, w)] + [jnp.asarray(0.3)]
    got = jax.jvp(_kernel_sum, (x, c, w, sigma), tuple(tangents))
    want = jax.jvp(direct_sum, (x, c, w, sigma), tuple(tangents))
    for g, v in zip(got, want):
        assert np.allclose(g, v, rtol=1e-12, atol=1e-13)
    t = (jnp.asarray(rng.normal(size=(5, 3))), jnp.asarray(0.2),
         jnp.asarray(rng.normal(size=(5, 3))) * mask[:, None])
    got = jax.jvp(lambda a, s, d: _spread_weights(a, s, d, mask), (c, sigma, dG), t)
    want = jax.jvp(direct_weights, (c, sigma, dG), t)
    for g, v in zip(got, want):
        assert np.allclose(g, v, rtol=1e-10, atol=1e-12)
    # and reverse mode (the gradient path transposes these rules)
    f = jax.grad(lambda a: jnp.sum(_kernel_sum(x, a, _spread_weights(a, sigma, dG, mask), sigma) ** 2))
    g = jax.grad(lambda a: jnp.sum(direct_sum(x, a, direct_weights(a, sigma, dG), sigma) ** 2))
    assert np.allclose(f(c), g(c), rtol=1e-10, atol=1e-12)
