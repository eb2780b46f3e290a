"""Knot vectors: validation, span search and B-spline basis functions.

Everything that depends only on a knot vector and a degree is *static*: it is
checked and pre-processed with numpy once, when a curve or surface is built,
and enters the traced computation as constants.  Only parameters, control
points and weights are traced arrays.

Basis functions follow the triangular Cox--de Boor scheme (The NURBS Book,
algorithms A2.2 and A2.3), vectorised over any number of parameters.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

__all__ = [
    "KnotVector",
    "local_basis_numpy",
    "basis_derivatives",
    "basis_functions",
    "find_span",
    "make_knot_vector",
]


class KnotVector(NamedTuple):
    """A validated, hashable knot vector with its degree.

    Attributes:
        knots: the full knot vector, ``n + degree + 1`` non-decreasing floats.
        degree: the polynomial degree ``p`` (1 to 9 are tested).
        n: the number of basis functions (control points).
    """

    knots: tuple[float, ...]
    degree: int
    n: int

    @property
    def domain(self) -> tuple[float, float]:
        """The parametric domain ``(knots[p], knots[n])``."""
        return (self.knots[self.degree], self.knots[self.n])

    @property
    def is_clamped(self) -> bool:
        """True when both ends have multiplicity ``degree + 1``."""
        p, k = self.degree, self.knots
        return k[0] == k[p] and k[self.n] == k[-1]

    def distinct(self) -> tuple[tuple[float, ...], tuple[int, ...]]:
        """Distinct knot values and their multiplicities (OCC's form)."""
        values: list[float] = []
        mults: list[int] = []
        for k in self.knots:
            if values and k == values[-1]:
                mults[-1] += 1
            else:
                values.append(k)
                mults.append(1)
        return tuple(values), tuple(mults)

    def multiplicity(self, value: float) -> int:
        """How many entries of the knot vector equal ``value`` exactly."""
        return sum(1 for k in self.knots if k == value)


def make_knot_vector(knots: ArrayLike, degree: int, n: int, name: str = "knots") -> KnotVector:
    """Validate a full knot vector for ``n`` control points of degree ``degree``.

    Raises:
        ValueError: naming ``name`` when the degree is not a positive integer,
            the length is not ``n + degree + 1``, the values are not finite and
            non-decreasing, the domain is empty, or a knot inside the domain
            has multiplicity above ``degree`` (the curve would be
            discontinuous).
    """
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)):
        raise ValueError(f"degree for {name} must be an int, got {degree!r}")
    degree = int(degree)
    if degree < 1:
        raise ValueError(f"degree for {name} must be >= 1, got {degree}")
    if n < degree + 1:
        raise ValueError(
            f"{name}: degree {degree} needs at least {degree + 1} control points, got {n}"
        )
    try:
        arr = np.asarray(knots, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 1-D sequence of numbers: {exc}") from None
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size != n + degree + 1:
        raise ValueError(
            f"{name} must have n + degree + 1 = {n} + {degree} + 1 = {n + degree + 1} "
            f"entries, got {arr.size}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    if np.any(np.diff(arr) < 0):
        bad = int(np.argmax(np.diff(arr) < 0))
        raise ValueError(
            f"{name} must be non-decreasing; entry {bad + 1} ({arr[bad + 1]!r}) "
            f"< entry {bad} ({arr[bad]!r})"
        )
    lo, hi = arr[degree], arr[n]
    if not lo < hi:
        raise ValueError(f"{name} gives an empty domain [{lo}, {hi}]")
    values, counts = np.unique(arr, return_counts=True)
    for value, count in zip(values, counts):
        limit = degree if lo < value < hi else degree + 1
        if count > limit:
            raise ValueError(
                f"{name}: knot {float(value)!r} has multiplicity {count}, more than {limit} "
                f"allowed for degree {degree}"
            )
    return KnotVector(tuple(float(k) for k in arr), degree, int(n))


# ----------------------------------------------------------------------------
# Span search and basis functions (traced)
# ----------------------------------------------------------------------------


def _span_counts(kv: KnotVector) -> tuple[int, tuple[tuple[float, int], ...]]:
    """Static data for the span search: a base index and the breakpoints.

    The span of ``u`` is the largest ``i`` in ``[p, n - 1]`` with
    ``knots[i] <= u`` and ``knots[i] < knots[i + 1]``; it equals
    ``base + sum(m_k * (u >= k))`` over the distinct knots strictly inside the
    domain.  Counting, rather than a binary search, vectorises well and keeps
    the domain end inside the last non-empty span.
    """
    p, n, k = kv.degree, kv.n, kv.knots
    lo, hi = k[p], k[n]
    base = p + sum(1 for i in range(p + 1, n) if k[i] == lo)
    breaks: dict[float, int] = {}
    for i in range(p + 1, n):
        if lo < k[i] < hi:
            breaks[k[i]] = breaks.get(k[i], 0) + 1
    return base, tuple(breaks.items())


def clamp_to_domain(u: Array, kv: KnotVector) -> Array:
    """Clamp parameters into the domain (values outside take the end value).

    Written with ``where`` rather than ``clip``: JAX splits the gradient of
    ``clip`` in half when ``u`` ties with a bound, which made parameter
    derivatives at the domain ends half their value.  Here d/du is 1 on the
    closed domain and 0 strictly outside it.
    """
    lo, hi = kv.domain
    return jnp.where((u >= lo) & (u <= hi), u, jnp.clip(u, lo, hi))


def find_span_static(u: Array, kv: KnotVector) -> Array:
    """Knot span index of (already clamped) parameters ``u``."""
    base, breaks = _span_counts(kv)
    span = jnp.full(u.shape, base, dtype=jnp.int32)
    for value, mult in breaks:
        span = span + jnp.where(u >= value, mult, 0).astype(jnp.int32)
    return span


@functools.lru_cache(maxsize=256)
def _span_table(kv: KnotVector) -> np.ndarray:
    """Static per-span table: the knot window and reciprocal knot differences.

    Row ``s - p`` holds ``knots[s - p + 1 .. s + p]`` followed by
    ``1 / (knots[s + r + 1] - knots[s + 1 - j + r])`` for ``j = 1..p``,
    ``r = 0..j-1`` (the Cox--de Boor denominators, 0 for empty intervals).
    Multiplying by stored reciprocals instead of dividing made the basis
    evaluation about ten times faster on the CPU; the denominators only
    depend on the knots, so this is exact up to one rounding.
    """
    p, n, k = kv.degree, kv.n, kv.knots
    rows = []
    for s in range(p, n):
        row = [k[s + j] for j in range(-p + 1, p + 1)]
        for j in range(1, p + 1):
            for r in range(j):
                d = k[s + r + 1] - k[s + 1 - j + r]
                row.append(1.0 / d if d > 0 else 0.0)
        rows.append(row)
    return np.array(rows, dtype=np.float64)


@functools.lru_cache(maxsize=256)
def _power_table(kv: KnotVector) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Static per-span power form of the basis: ``(mid, inv_h, coef)``.

    On the non-empty span ``s`` (row ``s - p``) with midpoint ``mid`` and
    length ``h``, the local coordinate ``x = (u - mid) / h`` lies in
    ``[-1/2, 1/2]`` and the non-zero basis functions are the polynomials
    ``N_{s-p+i}(u) = sum_a coef[s - p, a, i] * x**a``.  Centring keeps the
    monomial coefficients small (their absolute sum at ``|x| = 1/2`` is at
    most ``2**p``, against ``3**p`` for ``x`` in ``[0, 1]``).  The
    coefficients come from the Cox--de Boor recursion on polynomials in
    extended precision; rows of empty spans (never selected) are zero.
    """
    p, n = kv.degree, kv.n
    k = np.asarray(kv.knots, dtype=np.longdouble)
    rows = n - p
    mid = np.zeros(rows)
    inv_h = np.zeros(rows)
    coef = np.zeros((rows, p + 1, p + 1))
    for s in range(p, n):
        h = k[s + 1] - k[s]
        if not h > 0:
            continue
        m = (k[s] + k[s + 1]) / 2
        # polys[r]: coefficients (ascending powers of x) of N_{s-j+r, j}.
        polys = [np.ones(1, dtype=np.longdouble)]
        for j in range(1, p + 1):
            new = [np.zeros(j + 1, dtype=np.longdouble) for _ in range(j + 1)]
            for r in range(j):
                i = s - j + 1 + r  # polys[r] is N_{i, j-1}
                # N_{i-1,j} gets (k[i+j-1+1] - u) / (k[i+j] - k[i]) * N_{i,j-1}
                d = k[i + j] - k[i]
                if d > 0:
                    lin = np.array([(k[i + j] - m) / d, -h / d], dtype=np.longdouble)
                    new[r] = new[r] + np.convolve(polys[r], lin)[: j + 1]
                # N_{i,j} gets (u - k[i]) / (k[i+j] - k[i]) * N_{i,j-1}
                if d > 0:
                    lin = np.array([(m - k[i]) / d, h / d], dtype=np.longdouble)
                    new[r + 1] = new[r + 1] + np.convolve(polys[r], lin)[: j + 1]
            polys = new
        mid[s - p] = float(m)
        inv_h[s - p] = float(1 / h)
        for i in range(p + 1):
            coef[s - p, :, i] = np.asarray(polys[i], dtype=np.float64)
    return mid, inv_h, coef


def _span_data(u: Array, span: Array, kv: KnotVector):
    """Per-parameter knot window and reciprocals: returns (left, right, inv).

    Each table column is gathered on its own: one gather of a whole table row
    made XLA materialise an (N, columns) array and ran 2-3 times slower.
    """
    p = kv.degree
    table = _span_table(kv)
    local = span - p

    def column(c: int) -> Array:
        return jnp.asarray(table[:, c]).at[local].get(mode="promise_in_bounds")

    window = [column(j) for j in range(2 * p)]
    # knots[span + j] is window[p - 1 + j] for j in [-p + 1, p].
    left = [None] + [u - window[p - j] for j in range(1, p + 1)]
    right = [None] + [window[p - 1 + j] - u for j in range(1, p + 1)]
    inv: dict[tuple[int, int], Array] = {}
    c = 2 * p
    for j in range(1, p + 1):
        for r in range(j):
            inv[j, r] = column(c)
            c += 1
    return left, right, inv


def basis_values(u: Array, span: Array, kv: KnotVector) -> list[Array]:
    """The ``p + 1`` non-zero basis functions ``N_{span-p+i}(u)`` (A2.2)."""
    p = kv.degree
    left, right, inv = _span_data(u, span, kv)
    values = [jnp.ones_like(u)]
    for j in range(1, p + 1):
        saved = jnp.zeros_like(u)
        new = []
        for r in range(j):
            temp = values[r] * inv[j, r]
            new.append(saved + right[r + 1] * temp)
            saved = left[j - r] * temp
        new.append(saved)
        values = new
    return values


def basis_value_derivatives(u: Array, span: Array, kv: KnotVector, order: int) -> list[list[Array]]:
    """Derivatives ``[k][i]`` of the non-zero basis functions, k = 0..order (A2.3).

    Orders above the degree are exact zeros.
    """
    p = kv.degree
    left, right, inv = _span_data(u, span, kv)
    zero = jnp.zeros_like(u)
    # ndu[r][j] (r <= j): basis functions of degree j; the knot differences
    # of the lower triangle of The NURBS Book's table are the static
    # reciprocals inv[j, r].
    ndu: list[list[Array]] = [[zero] * (p + 1) for _ in range(p + 1)]
    ndu[0][0] = jnp.ones_like(u)
    for j in range(1, p + 1):
        saved = zero
        for r in range(j):
            temp = ndu[r][j - 1] * inv[j, r]
            ndu[r][j] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        ndu[j][j] = saved
    top = min(order, p)
    ders: list[list[Array]] = [[ndu[j][p] for j in range(p + 1)]]
    for _ in range(1, top + 1):
        ders.append([zero] * (p + 1))
    for r in range(p + 1):
        a: list[list] = [[None] * (p + 1) for _ in range(2)]
        s1, s2 = 0, 1
        a[0][0] = 1.0
        for k in range(1, top + 1):
            d = zero
            rk, pk = r - k, p - k
            if r >= k:
                a[s2][0] = a[s1][0] * inv[pk + 1, rk]
                d = a[s2][0] * ndu[rk][pk]
            j1 = 1 if rk >= -1 else -rk
            j2 = k - 1 if r - 1 <= pk else p - r
            for j in range(j1, j2 + 1):
                a[s2][j] = (a[s1][j] - a[s1][j - 1]) * inv[pk + 1, rk + j]
                d = d + a[s2][j] * ndu[rk + j][pk]
            if r <= pk:
                a[s2][k] = -a[s1][k - 1] * inv[pk + 1, r]
                d = d + a[s2][k] * ndu[r][pk]
            ders[k][r] = d
            s1, s2 = s2, s1
    factor = p
    for k in range(1, top + 1):
        ders[k] = [factor * d for d in ders[k]]
        factor *= p - k
    for _ in range(top + 1, order + 1):
        ders.append([zero] * (p + 1))
    return ders


# ----------------------------------------------------------------------------
# Public, dense helpers
# ----------------------------------------------------------------------------


def find_span(u: ArrayLike, knots: ArrayLike, degree: int) -> Int[Array, "..."]:
    """Index ``i`` of the knot span ``[knots[i], knots[i+1])`` holding each ``u``.

    Parameters outside the domain are clamped to it first; the domain end
    belongs to the last non-empty span.
    """
    knots_arr = np.asarray(knots, dtype=np.float64)
    kv = make_knot_vector(knots_arr, degree, knots_arr.size - degree - 1)
    u = clamp_to_domain(jnp.asarray(u, dtype=jnp.float64), kv)
    return find_span_static(u, kv)


def basis_functions(u: ArrayLike, knots: ArrayLike, degree: int) -> Float[Array, "... n"]:
    r"""All ``n`` B-spline basis functions $N_{i,p}(u)$ at ``u`` (dense, (..., n)).

    Parameters outside the domain are clamped to it.  The rows sum to one
    inside the domain of a clamped knot vector (partition of unity).
    """
    return basis_derivatives(u, knots, degree, 0)[..., 0, :]


def basis_derivatives(
    u: ArrayLike, knots: ArrayLike, degree: int, order: int
) -> Float[Array, "... order+1 n"]:
    r"""Basis functions and their derivatives, dense: ``[..., k, i]`` = $N^{(k)}_{i,p}(u)$."""
    knots_arr = np.asarray(knots, dtype=np.float64)
    kv = make_knot_vector(knots_arr, degree, knots_arr.size - degree - 1)
    order = _check_order(order)
    u = clamp_to_domain(jnp.asarray(u, dtype=jnp.float64), kv)
    span = find_span_static(u, kv)
    ders = basis_value_derivatives(u, span, kv, order)
    local = jnp.stack([jnp.stack(row, axis=-1) for row in ders], axis=-2)  # (..., k, p+1)
    columns = (span - kv.degree)[..., None] + jnp.arange(kv.degree + 1)  # (..., p+1)
    onehot = columns[..., None] == jnp.arange(kv.n)  # (..., p+1, n)
    return jnp.einsum("...ki,...in->...kn", local, onehot.astype(local.dtype))


def _span_numpy(u: np.ndarray, k: np.ndarray, p: int) -> np.ndarray:
    n = k.size - p - 1
    span = np.clip(np.searchsorted(k, u, side="right") - 1, p, n - 1)
    while True:
        empty = k[span] == k[span + 1]
        if not empty.any():
            return span
        span = np.where(empty, span - 1, span)


def _triangle_numpy(u: np.ndarray, k: np.ndarray, span: np.ndarray, p: int) -> np.ndarray:
    """The ``p + 1`` non-zero degree-``p`` basis functions at ``span`` (The NURBS Book A2.2)."""
    values = np.zeros((u.size, p + 1))
    values[:, 0] = 1.0
    left = np.zeros((u.size, p + 1))
    right = np.zeros((u.size, p + 1))
    for j in range(1, p + 1):
        left[:, j] = u - k[span + 1 - j]
        right[:, j] = k[span + j] - u
        saved = np.zeros(u.size)
        for r in range(j):
            temp = values[:, r] / (right[:, r + 1] + left[:, j - r])
            values[:, r] = saved + right[:, r + 1] * temp
            saved = left[:, j - r] * temp
        values[:, j] = saved
    return values


def local_basis_numpy(u, knots, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Static (numpy) counterpart of the basis evaluation, for precomputed rows.

    Returns ``(span, values)``: the span index of every parameter (clamped
    to the domain; the domain end lies in the last non-empty span) and the
    ``degree + 1`` non-zero basis functions ``N_{span - p + a}`` there
    (The NURBS Book A2.2), shapes ``(N,)`` and ``(N, degree + 1)``.
    """
    k = np.asarray(knots, dtype=np.float64)
    p = int(degree)
    u = np.clip(np.asarray(u, dtype=np.float64).ravel(), k[p], k[k.size - p - 1])
    span = _span_numpy(u, k, p)
    return span, _triangle_numpy(u, k, span, p)


def local_basis_derivatives_numpy(u, knots, degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(span, N, N')``: as `local_basis_numpy`, plus the first derivatives of the same
    ``degree + 1`` basis functions, from the degree ``p - 1`` ones at the same span
    (The NURBS Book eq. 2.9)."""
    k = np.asarray(knots, dtype=np.float64)
    p = int(degree)
    u = np.clip(np.asarray(u, dtype=np.float64).ravel(), k[p], k[k.size - p - 1])
    span = _span_numpy(u, k, p)
    values = _triangle_numpy(u, k, span, p)
    d = np.zeros_like(values)
    if p == 0:
        return span, values, d
    lower = _triangle_numpy(u, k, span, p - 1)  # N_{span-p+1+a, p-1}
    for a in range(p + 1):
        if a >= 1:
            den = k[span + a] - k[span - p + a]
            d[:, a] += np.where(den > 0, p * lower[:, a - 1] / np.where(den > 0, den, 1.0), 0.0)
        if a <= p - 1:
            den = k[span + a + 1] - k[span - p + a + 1]
            d[:, a] -= np.where(den > 0, p * lower[:, a] / np.where(den > 0, den, 1.0), 0.0)
    return span, values, d


def _check_order(order: int) -> int:
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise ValueError(f"order must be a non-negative int, got {order!r}")
    return int(order)


def binomial(n: int, k: int) -> int:
    """Binomial coefficient (static helper for rational derivatives)."""
    return math.comb(n, k)
