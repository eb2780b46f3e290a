r"""Radial basis kernels, written so that values *and* gradients are finite everywhere.

Every kernel is a function of the squared distance ``r2`` (and the support /
shape parameter ``sigma``), so that ``jax.grad`` never meets the undefined
gradient of ``|x|`` at ``x = 0``; kernels that need ``r`` itself take it from
a "double-where" safe square root.  With ``q = r / sigma``:

=========================  ===============================================  ==========
name                       $\phi$                                            min degree
=========================  ===============================================  ==========
``inverse_multiquadric``   $(q^2 + 1)^{-1/2}$                                 --
``multiquadric``           $(q^2 + 1)^{1/2}$                                  0
``gaussian``               $e^{-q^2}$                                         --
``thin_plate_spline``      $r^2 \log r$ (no sigma)                            1
``wendland_c0``            $(1 - q)_+^2$                                      --
``wendland_c2``            $(1 - q)_+^4 (1 + 4 q)$                            --
``wendland_c4``            $(1 - q)_+^6 (35 q^2 + 18 q + 3) / 3$              --
=========================  ===============================================  ==========

"min degree" is the lowest polynomial degree that makes interpolation well
posed for a conditionally positive definite kernel (-- : none needed).  The
Wendland kernels have compact support: they vanish for ``r >= sigma``.
``wendland_c0`` has a kink at ``r = 0``; its gradient there is taken as 0.
The C2 and C4 kernels have exact second derivatives at ``r = 0``
(``-20 / sigma**2`` and ``-56 / (3 sigma**2)`` along any direction).
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jaxtyping import Array

__all__ = ["KERNELS", "COMPACT_KERNELS", "kernel_function", "min_degree", "needs_sigma"]


def _safe_sqrt(r2: Array) -> Array:
    positive = r2 > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, r2, 1.0)), 0.0)


def _imq(r2, sigma):
    return 1.0 / jnp.sqrt(r2 / sigma**2 + 1.0)


def _mq(r2, sigma):
    return jnp.sqrt(r2 / sigma**2 + 1.0)


def _gaussian(r2, sigma):
    return jnp.exp(-r2 / sigma**2)


def _tps(r2, sigma):
    positive = r2 > 0
    safe = jnp.where(positive, r2, 1.0)
    return jnp.where(positive, 0.5 * r2 * jnp.log(safe), 0.0)


def _compact(poly: Callable[[Array], Array], power: int, near_zero: tuple[float, ...] | None = None):
    """A Wendland kernel ``(1 - q)_+^power * poly(q)``.

    ``near_zero``: the kernel's expanded polynomial coefficients in q, used
    for q < 1/2 with even powers taken from ``r2`` itself, so that second
    derivatives at r = 0 are exact (through the safe square root they would
    be 0); the factored form, accurate near q = 1, is used above.
    """

    def phi(r2, sigma):
        q = _safe_sqrt(r2) / sigma
        inside = q < 1.0
        one_minus = jnp.where(inside, 1.0 - q, 0.0)
        far = jnp.where(inside, one_minus**power * poly(q), 0.0)
        if near_zero is None:
            return far
        q2 = r2 / sigma**2
        even = sum(c * q2 ** (k // 2) for k, c in enumerate(near_zero) if k % 2 == 0)
        odd = sum(c * q2 ** (k // 2) for k, c in enumerate(near_zero) if k % 2 == 1)
        near = even + q * odd
        return jnp.where(q < 0.5, near, far)

    return phi


KERNELS: dict[str, Callable[[Array, Array], Array]] = {
    "inverse_multiquadric": _imq,
    "multiquadric": _mq,
    "gaussian": _gaussian,
    "thin_plate_spline": _tps,
    "wendland_c0": _compact(lambda q: jnp.ones_like(q), 2),
    "wendland_c2": _compact(lambda q: 1.0 + 4.0 * q, 4, (1.0, 0.0, -10.0, 20.0, -15.0, 4.0)),
    "wendland_c4": _compact(lambda q: (35.0 * q**2 + 18.0 * q + 3.0) / 3.0, 6,
                            (1.0, 0.0, -28.0 / 3.0, 0.0, 70.0, -448.0 / 3.0, 140.0, -64.0, 35.0 / 3.0)),
}
COMPACT_KERNELS = frozenset({"wendland_c0", "wendland_c2", "wendland_c4"})
_MIN_DEGREE = {"thin_plate_spline": 1, "multiquadric": 0}
_NO_SIGMA = frozenset({"thin_plate_spline"})


def kernel_function(name: str) -> Callable[[Array, Array], Array]:
    """The kernel ``phi(r2, sigma)`` of that name (ValueError listing the names otherwise)."""
    try:
        return KERNELS[name]
    except KeyError:
        raise ValueError(f"kernel must be one of {sorted(KERNELS)}, got {name!r}") from None


def min_degree(name: str) -> int:
    """Lowest polynomial degree that makes the kernel's interpolation well posed (-1: none)."""
    kernel_function(name)
    return _MIN_DEGREE.get(name, -1)


def needs_sigma(name: str) -> bool:
    kernel_function(name)
    return name not in _NO_SIGMA
