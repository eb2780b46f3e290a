r"""Multi-step RBF morphing $d_M = d_S \circ \dots \circ d_1$ (the paper, section 3.1).

Each step ``s`` has its own handles, kernel and support ``sigma``.  Writing
$T_s(x) = x + d_s(x)$ for the position map of step ``s``, the morph moves a
point ``x`` to $T_S(\dots T_1(x))$, i.e. $d_M(x) = T_S \circ \dots \circ T_1(x) - x$.

Step ``s`` is trained on its handles at their *passive* positions
$H'_s = T_{s-1} \circ \dots \circ T_1(H_s)$ -- where the earlier steps carried
them together with the shape -- with that step's user displacements
$\delta_s$; its fixed handles (zero displacement) are carried the same way.
So handles placed on the surface for a local step stay on the surface after a
global step, as the paper requires.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from ..rbf import RBFInterpolator, coincident_pairs, kernel_function, min_degree, needs_sigma

__all__ = ["HandlePositions", "MorphResult", "MorphStep", "MultiStepMorph"]


class HandlePositions(NamedTuple):
    """Positions of one step's handles: reference, after earlier steps, after this step."""

    initial: Array
    passive: Array
    final: Array


class MorphResult(NamedTuple):
    """Displaced points and, per step, the positions of its handles."""

    points: Array
    handles: tuple[HandlePositions, ...]


class MorphStep(eqx.Module):
    """One RBF deformation step.

    Args:
        handles: (n, 3) or (n, 2) handle positions on the reference shape.
        kernel: RBF kernel name (``"inverse_multiquadric"`` for global,
            low-frequency steps, ``"wendland_c2"`` for local ones, ...).
        sigma: the kernel's support / shape parameter.
        fixed: optional (m, Q) extra handles whose displacement is always
            zero (e.g. control points of a duct inlet that must not move).
        degree: polynomial augmentation of the RBF (see `RBFInterpolator`);
            None: the kernel's minimum (none for the paper's kernels).
    """

    handles: Float[Array, "n q"]
    fixed: Float[Array, "m q"]
    sigma: Float[Array, ""]
    kernel: str = eqx.field(static=True)
    degree: int | None = eqx.field(static=True)

    def __init__(self, handles: ArrayLike, kernel: str = "inverse_multiquadric",
                 sigma: float | ArrayLike = 1.0, fixed: ArrayLike | None = None,
                 degree: int | None = None):
        kernel_function(kernel)
        handles = jnp.asarray(handles, dtype=jnp.float64)
        if handles.ndim != 2 or handles.shape[1] not in (2, 3) or handles.shape[0] < 1:
            raise ValueError(f"handles must have shape (n, 2) or (n, 3), got {handles.shape}")
        if fixed is None:
            fixed = jnp.zeros((0, handles.shape[1]))
        fixed = jnp.asarray(fixed, dtype=jnp.float64)
        if fixed.ndim != 2 or fixed.shape[1] != handles.shape[1]:
            raise ValueError(
                f"fixed must have shape (m, {handles.shape[1]}) like the handles, got {fixed.shape}"
            )
        _check_step(handles, fixed, kernel, sigma, degree)
        self.handles = handles
        self.fixed = fixed
        self.sigma = jnp.asarray(sigma, dtype=jnp.float64)
        self.kernel = kernel
        self.degree = degree

    @property
    def n_handles(self) -> int:
        return int(self.handles.shape[0])

    def __repr__(self) -> str:
        """One line (equinox would print the handle arrays)."""
        parts = [f"{self.n_handles} handles in {self.dimension}-D", self.kernel]
        if needs_sigma(self.kernel) and not isinstance(self.sigma, jax.core.Tracer):
            parts.append(f"sigma {float(self.sigma):.4g}")
        if self.fixed.shape[0]:
            parts.append(f"{int(self.fixed.shape[0])} fixed")
        return "MorphStep(" + ", ".join(parts) + ")"

    @property
    def dimension(self) -> int:
        return int(self.handles.shape[1])

    def fit(self, passive_handles: Array, passive_fixed: Array, displacements: Array):
        """The step's RBF displacement field trained at the passive positions."""
        centers = jnp.concatenate([passive_handles, passive_fixed], axis=0)
        values = jnp.concatenate([displacements, jnp.zeros_like(passive_fixed)], axis=0)
        return RBFInterpolator(centers, values, kernel=self.kernel, sigma=self.sigma,
                               degree=self.degree)


def _check_step(handles, fixed, kernel, sigma, degree) -> None:
    """Checks made when the step is built (the fit itself runs inside jit, unchecked)."""
    if degree is not None and degree not in (-1, 0, 1):
        raise ValueError(f"degree must be None, -1, 0 or 1, got {degree!r}")
    if degree is not None and degree < min_degree(kernel):
        raise ValueError(
            f"kernel {kernel!r} needs a polynomial of degree >= {min_degree(kernel)}, got {degree}"
        )
    if isinstance(sigma, jax.core.Tracer) or isinstance(handles, jax.core.Tracer) or isinstance(
        fixed, jax.core.Tracer
    ):
        return
    if needs_sigma(kernel):
        s = np.asarray(sigma, dtype=float)
        if s.shape != () or not np.isfinite(s) or not s > 0:
            raise ValueError(f"sigma must be a positive number, got {sigma!r}")
    points = np.concatenate([np.asarray(handles), np.asarray(fixed)])
    if not np.all(np.isfinite(points)):
        raise ValueError("handles and fixed must be finite")
    n = handles.shape[0]
    pairs = coincident_pairs(points)
    if pairs:
        def name(i):
            return f"handles[{i}]" if i < n else f"fixed[{i - n}]"

        shown = ", ".join(f"{name(i)} and {name(j)}" for i, j in pairs[:5])
        raise ValueError(f"coincident handles: {shown}" + (" ..." if len(pairs) > 5 else ""))


class MultiStepMorph(eqx.Module):
    """The composition of several `MorphStep` s (any number, applied in order)."""

    steps: tuple[MorphStep, ...]

    def __init__(self, steps):
        steps = tuple(steps)
        if not steps:
            raise ValueError("steps: a MultiStepMorph needs at least one MorphStep")
        for i, s in enumerate(steps):
            if not isinstance(s, MorphStep):
                raise ValueError(f"steps[{i}] must be a MorphStep, got {type(s).__name__}")
            if s.dimension != steps[0].dimension:
                raise ValueError(
                    f"steps[{i}] handles are {s.dimension}-D but steps[0] handles are "
                    f"{steps[0].dimension}-D"
                )
        self.steps = steps

    @property
    def dimension(self) -> int:
        return self.steps[0].dimension

    @property
    def n_handles(self) -> tuple[int, ...]:
        return tuple(s.n_handles for s in self.steps)

    def __repr__(self) -> str:
        """One line: the steps' handles and kernels."""
        steps = "; ".join(repr(s)[len("MorphStep("):-1] for s in self.steps)
        return f"MultiStepMorph({len(self.steps)} step{'s' if len(self.steps) != 1 else ''}: {steps})"

    def _check(self, points: Array, displacements) -> list[Array]:
        if points.ndim != 2 or points.shape[1] != self.dimension:
            raise ValueError(
                f"points must have shape (N, {self.dimension}), got {points.shape}"
            )
        displacements = list(displacements)
        if len(displacements) != len(self.steps):
            raise ValueError(
                f"displacements: expected one array per step ({len(self.steps)}), "
                f"got {len(displacements)}"
            )
        out = []
        for s, (step, d) in enumerate(zip(self.steps, displacements)):
            d = jnp.asarray(d, dtype=jnp.float64)
            if d.shape != step.handles.shape:
                raise ValueError(
                    f"displacements[{s}] must have shape {step.handles.shape}, got {d.shape}"
                )
            out.append(d)
        return out

    def __call__(self, points: ArrayLike, displacements) -> MorphResult:
        """Move ``points`` (N, Q) by the composed morph.

        Args:
            points: (N, Q) points to move (e.g. NURBS control points).
            displacements: one (n_s, Q) array of handle displacements per step.

        Returns:
            ``MorphResult(points, handles)``: the moved points and, per step,
            ``HandlePositions(initial, passive, final)``.
        """
        points = jnp.asarray(points, dtype=jnp.float64)
        displacements = self._check(points, displacements)
        return _compose(self, points, displacements)

    def displacement(self, points: ArrayLike, displacements) -> Array:
        r"""$d_M$(points): the total displacement (N, Q)."""
        points = jnp.asarray(points, dtype=jnp.float64)
        return self(points, displacements).points - points


@eqx.filter_jit
def _compose(morph: MultiStepMorph, points: Array, displacements: list[Array]) -> MorphResult:
    """The composition itself (compiled once per shape; inlined under an outer jit)."""
    # Everything that later steps need is carried along: the points, and
    # the handles / fixed handles of every step.
    sizes = [points.shape[0]]
    for st in morph.steps:
        sizes += [st.handles.shape[0], st.fixed.shape[0]]
    carried = jnp.concatenate(
        [points] + [a for st in morph.steps for a in (st.handles, st.fixed)], axis=0
    )
    offsets = [0]
    for n in sizes:
        offsets.append(offsets[-1] + n)

    def part(x, k):
        return x[offsets[k]:offsets[k + 1]]

    positions = []
    for s, (step, delta) in enumerate(zip(morph.steps, displacements)):
        passive_h, passive_f = part(carried, 1 + 2 * s), part(carried, 2 + 2 * s)
        field = step.fit(passive_h, passive_f, delta)
        positions.append(HandlePositions(step.handles, passive_h, passive_h + delta))
        # later steps' handles and all points move; earlier handles are done
        start = offsets[1 + 2 * (s + 1)] if s + 1 < len(morph.steps) else offsets[-1]
        moving = jnp.concatenate([carried[: offsets[1]], carried[start:]], axis=0)
        moved = moving + field(moving)
        carried = jnp.concatenate(
            [moved[: offsets[1]], carried[offsets[1]:start], moved[offsets[1]:]], axis=0
        )
    return MorphResult(carried[: offsets[1]], tuple(positions))
