"""`check_gradient`: automatic derivatives of a `Parameterization` against finite differences.

Finite differences live here (and in the tests) only: the library's
derivatives are ``jax.jacfwd`` / ``jax.vjp``.  This is the check a user runs
before trusting a gradient in an optimization, one row per design variable.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["FD_STEP", "GradientCheck", "check_gradient"]

#: The one default finite-difference step (in units of b) of the library and the command line.  On the
#: ONERA M6 domain STEP with G0 repair, 1e-6 failed at 3.4e-5 relative error (round-off of the repaired
#: model, smooth in b to about 1e-10) where 1e-5 passed.
FD_STEP = 1e-5

_SCHEMES = ("central", "central4", "forward")


class GradientCheck(NamedTuple):
    """Per-DoF comparison of automatic and finite-difference derivatives.

    Without ``dFdx``: ``ad`` and ``fd`` are the Jacobian columns (output
    shape + (n_dof,)), and the errors compare column k of both.  With
    ``dFdx``: ``ad`` and ``fd`` are the gradients (n_dof,) of
    F = sum(dFdx * x(b)).

    Attributes:
        ad, fd: the automatic and the finite-difference derivatives.
        abs_error: per DoF, the largest absolute difference.
        rel_error: per DoF, ``abs_error`` divided by the largest magnitude
            of that DoF's finite-difference derivative (of the gradient
            entry with ``dFdx``); where that is 0, divided by the largest
            magnitude over all DoFs (0 / 0 gives 0).
        step, scheme, output: how the differences were taken.
    """

    ad: np.ndarray
    fd: np.ndarray
    abs_error: np.ndarray
    rel_error: np.ndarray
    step: float
    scheme: str
    output: object

    @property
    def max_relative_error(self) -> float:
        return float(self.rel_error.max()) if self.rel_error.size else 0.0

    def table(self) -> str:
        """A plain-text table, one row per design variable."""
        n = self.rel_error.shape[0]
        ad = self.ad.reshape(-1, n) if self.ad.ndim > 1 else self.ad[None]
        fd = self.fd.reshape(-1, n) if self.fd.ndim > 1 else self.fd[None]
        head = ("  dof   |AD|max        |FD|max        abs error      rel error" if self.ad.ndim > 1
                else "  dof   AD             FD             abs error      rel error")
        lines = [f"gradient check ({self.scheme} differences, step {self.step:g}, output {self.output!r})",
                 head]
        for k in range(n):
            a = np.abs(ad[:, k]).max() if self.ad.ndim > 1 else ad[0, k]
            f = np.abs(fd[:, k]).max() if self.fd.ndim > 1 else fd[0, k]
            lines.append(f"  {k:3d}  {a: .6e}  {f: .6e}  {self.abs_error[k]:.3e}"
                         f"      {self.rel_error[k]:.3e}")
        lines.append(f"  largest relative error {self.max_relative_error:.3e}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.table()


def check_gradient(param, b, dFdx=None, step: float = FD_STEP, scheme: str = "central",
                   output="surface_nodes", dofs=None) -> GradientCheck:
    """Compare ``param.jacobian`` (or ``param.gradient`` with ``dFdx``) with finite differences.

    Args:
        param: a `Parameterization`.
        b: the design vector where the derivatives are taken.
        dFdx: optional sensitivity shaped like the output; given, the
            gradient of ``sum(dFdx * x(b))`` is checked (the adjoint path,
            ``jax.vjp``); None: the whole Jacobian (``jax.jacfwd``).
        step: the finite-difference step in units of b (the same for every
            DoF; design variables are usually scaled to O(1)).
        scheme: ``"central"`` (error O(step^2), 2 evaluations per DoF),
            ``"central4"`` (the five-point central stencil, O(step^4), 4 per
            DoF: for outputs whose evaluation rounds off at 1e-10 or so, such
            as a G0 repair keeping singular values down to 1e-6 of the largest,
            where no step of the two-point stencil is both small enough for
            its truncation and large enough for the round-off) or
            ``"forward"`` (O(step), 1 per DoF).
        output: which output (see `Parameterization.evaluate`).
        dofs: the design variables to check (default: all); the others get
            zero error.

    Returns a `GradientCheck`; ``print`` it for the table.
    """
    if scheme not in _SCHEMES:
        raise ValueError(f"scheme must be one of {_SCHEMES}, got {scheme!r}")
    if not np.isfinite(step) or not step > 0:
        raise ValueError(f"step must be a positive number, got {step!r}")
    b = np.asarray(b, dtype=np.float64)
    if b.shape != (param.size,):
        raise ValueError(f"b must have shape ({param.size},), got {b.shape}")
    n = param.size
    dofs = range(n) if dofs is None else [int(k) for k in dofs]
    for k in dofs:
        if not 0 <= k < n:
            raise ValueError(f"dofs: {k} out of range ({n} design variables)")

    base = np.asarray(param.evaluate(b, output))
    if dFdx is not None:
        g = np.asarray(dFdx, dtype=np.float64)
        if g.shape != base.shape:
            raise ValueError(f"dFdx must have the output's shape {base.shape}, got {g.shape}")
        ad = np.asarray(param.gradient(b, g, output))
        fd = np.zeros(n)
    else:
        ad = np.asarray(param.jacobian(b, output))
        fd = np.zeros_like(ad)

    def value(x):
        y = np.asarray(param.evaluate(x, output))
        return float(np.sum(g * y)) if dFdx is not None else y

    f0 = value(b) if scheme == "forward" else None
    for k in dofs:
        e = np.zeros(n)
        e[k] = step
        if scheme == "central":
            d = (value(b + e) - value(b - e)) / (2 * step)
        elif scheme == "central4":
            d = (8.0 * (value(b + e) - value(b - e)) - (value(b + 2 * e) - value(b - 2 * e))) / (12 * step)
        else:
            d = (value(b + e) - f0) / step
        fd[..., k] = d

    diff = np.abs(ad - fd).reshape(-1, n)
    scale = np.abs(fd).reshape(-1, n).max(axis=0)
    abs_error = diff.max(axis=0)
    overall = scale.max() if scale.size else 0.0
    denom = np.where(scale > 0, scale, overall)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel_error = np.where(denom > 0, abs_error / np.where(denom > 0, denom, 1.0), 0.0)
    skipped = np.setdiff1d(np.arange(n), np.asarray(list(dofs), dtype=int))
    abs_error[skipped] = 0.0
    rel_error[skipped] = 0.0
    return GradientCheck(ad, fd, abs_error, rel_error, float(step), scheme, output)
