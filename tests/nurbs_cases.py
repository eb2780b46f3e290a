"""Random NURBS data for the tests (plain helper module, not a test file).

Knot vectors are non-uniform, with random interior multiplicities up to the
degree, on a domain that is not [0, 1]; weights are random and positive.
"""

from __future__ import annotations

import numpy as np

from jaxmorph import NurbsCurve, NurbsSurface


def random_knots(rng, n: int, degree: int, lo: float = -0.7, hi: float = 2.3,
                 clamped: bool = True) -> tuple[float, ...]:
    """A full knot vector for ``n`` poles with interior multiplicities <= degree."""
    n_inner = n - degree - 1
    values: list[float] = []
    while len(values) < n_inner:
        k = float(rng.uniform(lo, hi))
        mult = int(rng.integers(1, degree + 1)) if rng.uniform() < 0.35 else 1
        mult = min(mult, n_inner - len(values))
        values.extend([k] * mult)
    inner = sorted(values)
    if clamped:
        return (lo,) * (degree + 1) + tuple(inner) + (hi,) * (degree + 1)
    # unclamped: distinct end knots spread outside the domain
    left = tuple(sorted(lo - rng.uniform(0.05, 0.5, size=degree))) + (lo,)
    right = (hi,) + tuple(sorted(hi + rng.uniform(0.05, 0.5, size=degree)))
    return left + tuple(inner) + right


def random_curve(rng, degree: int, dim: int = 3, n: int | None = None,
                 rational: bool = True, clamped: bool = True) -> NurbsCurve:
    n = n if n is not None else degree + 1 + int(rng.integers(1, 6))
    knots = random_knots(rng, n, degree, clamped=clamped)
    points = rng.normal(size=(n, dim)) * np.array([1.0, 2.0, 0.5][:dim])
    weights = rng.uniform(0.4, 2.5, size=n) if rational else None
    return NurbsCurve(points, knots, degree, weights)


def random_surface(rng, degree_u: int, degree_v: int, rational: bool = True,
                   nu: int | None = None, nv: int | None = None) -> NurbsSurface:
    nu = nu if nu is not None else degree_u + 1 + int(rng.integers(1, 5))
    nv = nv if nv is not None else degree_v + 1 + int(rng.integers(1, 5))
    ku = random_knots(rng, nu, degree_u, lo=-0.4, hi=1.9)
    kv = random_knots(rng, nv, degree_v, lo=0.3, hi=3.1)
    grid = np.stack(np.meshgrid(np.linspace(0, 3, nu), np.linspace(0, 2, nv), indexing="ij"), -1)
    points = np.concatenate([grid, np.zeros((nu, nv, 1))], -1) + rng.normal(size=(nu, nv, 3)) * 0.3
    weights = rng.uniform(0.4, 2.5, size=(nu, nv)) if rational else None
    return NurbsSurface(points, ku, kv, degree_u, degree_v, weights)


def sample_curve_params(rng, curve: NurbsCurve, count: int) -> np.ndarray:
    """Random parameters plus every knot value inside the domain and both ends."""
    lo, hi = curve.domain
    knots = [k for k in set(curve.knots) if lo <= k <= hi]
    extra = np.array(sorted(knots) + [lo, hi])
    return np.concatenate([rng.uniform(lo, hi, size=count - extra.size), extra])


def sample_surface_params(rng, surface: NurbsSurface, count: int):
    (u0, u1), (v0, v1) = surface.domain
    ku = sorted(k for k in set(surface.knots_u) if u0 <= k <= u1)
    kv = sorted(k for k in set(surface.knots_v) if v0 <= k <= v1)
    uu, vv = np.meshgrid(ku, kv, indexing="ij")
    extra_u, extra_v = uu.ravel(), vv.ravel()
    m = count - extra_u.size
    u = np.concatenate([rng.uniform(u0, u1, size=m), extra_u])
    v = np.concatenate([rng.uniform(v0, v1, size=m), extra_v])
    return u, v


def bbox_diagonal(points) -> float:
    points = np.asarray(points).reshape(-1, np.asarray(points).shape[-1])
    return float(np.linalg.norm(points.max(0) - points.min(0)))
