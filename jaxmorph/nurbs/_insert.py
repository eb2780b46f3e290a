"""Knot insertion (Boehm's algorithm) and clamping as static linear maps.

Inserting a knot only depends on the knot vector, the degree and the new
knot, all static: the new homogeneous control points are a fixed linear
combination of the old ones.  The matrix of that combination is built once
with numpy by running The NURBS Book's algorithm A5.1 on the identity, and
applied with JAX, so the result stays differentiable with respect to control
points and weights.
"""

from __future__ import annotations

import functools

import numpy as np

from ._knots import KnotVector, make_knot_vector


def _boehm(kv: KnotVector, u: float, r: int) -> tuple[tuple[float, ...], np.ndarray]:
    """A5.1 on the identity: new knots and the ``(n + r, n)`` pole matrix."""
    p, n, knots = kv.degree, kv.n, kv.knots
    k = max(i for i in range(len(knots)) if knots[i] <= u)
    s = kv.multiplicity(u)
    up = np.asarray(knots)
    pw = np.eye(n)
    qw = np.zeros((n + r, n))
    qw[: k - p + 1] = pw[: k - p + 1]
    qw[k - s + r : n + r] = pw[k - s : n]
    rw = [pw[k - p + i].copy() for i in range(p - s + 1)]
    L = k - p
    for j in range(1, r + 1):
        L = k - p + j
        for i in range(p - j - s + 1):
            alpha = (u - up[L + i]) / (up[i + k + 1] - up[L + i])
            rw[i] = alpha * rw[i + 1] + (1.0 - alpha) * rw[i]
        qw[L] = rw[0]
        qw[k + r - j - s] = rw[p - j - s]
    for i in range(L + 1, k - s):
        qw[i] = rw[i - L]
    return knots[: k + 1] + (float(u),) * r + knots[k + 1 :], qw


@functools.lru_cache(maxsize=256)
def insertion_matrix(kv: KnotVector, u: float, times: int) -> tuple[KnotVector, np.ndarray]:
    """New knot vector and the ``(n + times, n)`` matrix mapping old to new poles.

    Raises:
        ValueError: when ``u`` is not strictly inside the domain, ``times`` is
            not a positive int, or the multiplicity of ``u`` would exceed the
            degree.
    """
    if isinstance(times, bool) or not isinstance(times, (int, np.integer)) or times < 1:
        raise ValueError(f"times must be a positive int, got {times!r}")
    lo, hi = kv.domain
    if not lo < u < hi:
        raise ValueError(f"knot {u!r} must lie strictly inside the domain ({lo}, {hi})")
    s = kv.multiplicity(u)
    if s + times > kv.degree:
        raise ValueError(
            f"inserting knot {u!r} {times} time(s) would give multiplicity {s + times}, "
            f"more than the degree {kv.degree}"
        )
    knots, matrix = _boehm(kv, float(u), int(times))
    return make_knot_vector(knots, kv.degree, kv.n + int(times)), matrix


@functools.lru_cache(maxsize=256)
def clamping_matrix(kv: KnotVector) -> tuple[KnotVector, np.ndarray]:
    """Clamped knot vector and the matrix giving an equal clamped B-spline.

    At an unclamped end ``a`` (``a = knots[p]`` or ``knots[n]``), ``a`` is
    inserted until its multiplicity is ``p``; the basis functions whose
    support lies outside the domain then no longer influence it and are
    dropped, and the end knots become ``p + 1`` copies of ``a`` (the one knot
    that changes only shapes the dropped part of the first/last kept basis
    function).  Domain and parameterization are unchanged.
    """
    if kv.is_clamped:
        return kv, np.eye(kv.n)
    p = kv.degree
    a, b = kv.domain
    knots: tuple[float, ...] = kv.knots
    matrix = np.eye(kv.n)
    current = kv
    for end in (a, b):
        missing = p - current.multiplicity(end)
        if missing > 0:
            knots, m = _boehm(current, end, missing)
            current = KnotVector(knots, p, current.n + missing)
            matrix = m @ matrix
    last_a = max(i for i, k in enumerate(knots) if k == a)
    first_b = min(i for i, k in enumerate(knots) if k == b)
    start = last_a - p
    stop = first_b  # exclusive
    new_knots = (a,) + knots[start + 1 : first_b + p] + (b,)
    return make_knot_vector(new_knots, p, stop - start), matrix[start:stop]
