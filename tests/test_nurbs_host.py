"""The host (NumPy) NURBS evaluators against OpenCASCADE.

`curve_derivatives_numpy` and `surface_derivatives_numpy` serve set-up work
and diagnostics (test-point placement, `jaxmorph.continuity`); they must meet
the same tolerances as the JAX kernels (see test_nurbs_occ.py): values <= 1e-12
of the diagonal, first derivatives <= 1e-10 and second <= 1e-8 of the largest
magnitude.  Parameters include every interior knot.
"""

from __future__ import annotations

import numpy as np
import pytest
from nurbs_cases import (
    bbox_diagonal,
    random_curve,
    random_surface,
    sample_curve_params,
    sample_surface_params,
)
from occ_reference import occ_curve_d2, occ_surface_d2
from test_nurbs_occ import CURVE_CASES, SURFACE_CASES

from jaxmorph.io import curve_to_occ, surface_to_occ
from jaxmorph.nurbs import curve_derivatives_numpy, surface_derivatives_numpy

N_POINTS = 2_000


def _rel(a, b, scale):
    return float(np.max(np.abs(a - b)) / scale)


@pytest.mark.parametrize("degree_u,degree_v,rational", SURFACE_CASES)
def test_host_surface_matches_occ(degree_u, degree_v, rational):
    rng = np.random.default_rng(7 + 100 * degree_u + 10 * degree_v + rational)
    surf = random_surface(rng, degree_u, degree_v, rational)
    u, v = sample_surface_params(rng, surf, N_POINTS)
    ref = occ_surface_d2(surface_to_occ(surf), u, v)  # [S, Su, Sv, Suu, Svv, Suv]
    d = surface_derivatives_numpy(surf, u, v, 2)
    assert d.shape == (u.size, 3, 3, 3)
    assert _rel(d[:, 0, 0], ref[:, 0], bbox_diagonal(surf.control_points)) <= 1e-12
    first_ref = np.stack([ref[:, 1], ref[:, 2]], 1)
    first = np.stack([d[:, 1, 0], d[:, 0, 1]], 1)
    assert _rel(first, first_ref, np.abs(first_ref).max()) <= 1e-10
    second_ref = np.stack([ref[:, 3], ref[:, 4], ref[:, 5]], 1)
    second = np.stack([d[:, 2, 0], d[:, 0, 2], d[:, 1, 1]], 1)
    assert _rel(second, second_ref, np.abs(second_ref).max()) <= 1e-8
    # orders above the requested total are left zero
    assert not d[:, 2, 1].any() and not d[:, 1, 2].any() and not d[:, 2, 2].any()


@pytest.mark.parametrize("degree,dim,rational", CURVE_CASES)
def test_host_curve_matches_occ(degree, dim, rational):
    rng = np.random.default_rng(3 + 10 * degree + dim)
    curve = random_curve(rng, degree, dim=dim, rational=rational)
    u = sample_curve_params(rng, curve, N_POINTS)
    ref = occ_curve_d2(curve_to_occ(curve), u)
    d = curve_derivatives_numpy(curve, u, 2)
    assert d.shape == (u.size, 3, dim)
    assert _rel(d[:, 0], ref[:, 0], bbox_diagonal(curve.control_points)) <= 1e-12
    assert _rel(d[:, 1], ref[:, 1], np.abs(ref[:, 1]).max()) <= 1e-10
    scale2 = np.abs(ref[:, 2]).max() or np.abs(ref[:, 1]).max()
    assert _rel(d[:, 2], ref[:, 2], scale2) <= 1e-8


def test_host_rejects_mismatched_parameters():
    rng = np.random.default_rng(0)
    surf = random_surface(rng, 2, 2, False)
    with pytest.raises(ValueError, match="same size"):
        surface_derivatives_numpy(surf, np.zeros(3), np.zeros(4))
