r"""`OutputSet`: several named outputs of one `Parameterization`, in two compiled stages.

A `Parameterization` compiles one function per output.  A component that
serves several outputs at once (surface nodes, point sets of several
disciplines, geometric constraints) wants more: evaluate the expensive part,
b -> morphed model (morph, G0 / G1 repair, re-trimming), once for all
outputs, and differentiate each output on its own.  `OutputSet` cuts the
pipeline there:

$$x_j(b) = F_j\bigl(m(b),\, b\bigr),$$

with stage 1 $m$: b -> the array leaves of the morphed model (those of
``eqx.filter(model, eqx.is_inexact_array)``; the static rest is the
reference's), and stage 2 $F_j$: one function per named output of those
arrays (surface-grid nodes, a projected point set, volume nodes, control
points, a constraint, or the RBF morph of fixed points, which needs b only).
Each stage is compiled once (each $F_j$ once per name).

Derivatives, stage by stage:

* ``jvp``: $\dot m = \partial m/\partial b\, \dot b$ once, then
  $\dot x_j = \partial F_j/\partial m\, \dot m$ for the requested j only;
* ``jacobian``: ``jax.jacfwd`` of stage 1 (one batched forward pass), each
  $F_j$ pushed over those columns by a vmapped ``jax.jvp``;
* ``linearize`` then `Linearization.vjp`: stage 1's forward pass is run
  once with its residuals kept (``jax.vjp`` returns its pull-back as a
  pytree, ``jax.tree_util.Partial``, so it crosses ``jit``); a reverse
  product with seeds $\bar x_j$ on some outputs pulls back through those
  $F_j$ only (each linearized on first use at this b), sums the model
  cotangents, and runs stage 1's backward pass once.  An output whose seed
  is not given is never evaluated: with only a constraint's seed, the grid
  update is not run at all.

Leaves of stage 1 that do not depend on b (found once by a dependency walk
over its jaxpr: p-curves without re-trimming, faces that never move) are
held constant in every stage-2 derivative: no tangent is pushed through
them and no cotangent pulled back into them.  For the enclosed volume of the
G0-repaired demo wing this cut the constraint's reverse pass by more than
half (the quadrature nodes sit on the p-curves: their parameter derivatives
were the costly part).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jex_core
from jaxtyping import Array, ArrayLike

from ..grid import ProjectedCurveGrid, ProjectedGrid
from ._parameterization import Parameterization

__all__ = ["Linearization", "OutputSet"]

_KINDS = ("surface_nodes", "volume_nodes", "control_points")


def _add(a, b):
    """Sum of two model cotangents (None where a leaf has none)."""
    if a is None:
        return b
    if b is None:
        return a
    return jax.tree_util.tree_map(jnp.add, a, b)


@jax.jit
def _pull(pullback, cotangent):
    return pullback(cotangent)[0]


def _depends_on_inputs(jaxpr) -> list[bool]:
    """For each output of ``jaxpr``: whether it depends on an input (not only on constants)."""
    dep: set = set(jaxpr.invars)
    for eqn in jaxpr.eqns:
        if any(not isinstance(v, jex_core.Literal) and v in dep for v in eqn.invars):
            dep.update(eqn.outvars)
    return [not isinstance(v, jex_core.Literal) and v in dep for v in jaxpr.outvars]


def _fill_pull(pullback, zeros, cotangent):
    """A stage-2 pull-back over the varying leaves, with zeros for the constant ones."""
    d_var, d_b = pullback(cotangent)
    return eqx.combine(d_var, zeros), d_b


class _ModelStage:
    """Stage 1, b -> the array leaves of the morphed model, compiled once per `Parameterization`."""

    def __init__(self, parameterization: Parameterization):
        self.parameterization = parameterization
        self._static = None
        self._varying = None
        self._compiled: dict[str, Callable] = {}

    @classmethod
    def of(cls, parameterization: Parameterization) -> _ModelStage:
        key = ("output_set", None)  # kept with the parameterization's own compiled functions
        stage = parameterization._compiled.get(key)
        if stage is None:
            stage = parameterization._compiled[key] = cls(parameterization)
        return stage

    def arrays(self, stages, b):
        return eqx.filter(self.parameterization._model(stages, b), eqx.is_inexact_array)

    def checked(self, stages, b):
        """`arrays` and the G0 repair's `G0Corrections` (None without G0), for the host-side bounds check."""
        found: list = []
        model = self.parameterization._model(stages, b, found)
        return eqx.filter(model, eqx.is_inexact_array), (found[0] if found else None)

    def check(self, stages, b):
        """Stage 1's arrays at b, its G0 corrections checked on the host (`G0Repair.check`: a
        `RepairError`, or a warning, for a correction out of bounds), as `Parameterization` does."""
        arrays, corrections = self.compiled("checked")(stages, b)
        self.parameterization._check_corrections(corrections, b)
        return arrays

    def ensure_checked(self, stages, b) -> None:
        """Run `check` at b unless this b has been checked already (derivatives carry no check)."""
        if self.parameterization._needs_check(b):
            self.check(stages, b)

    def static(self):
        """The model's static part (topology, degrees, knots): the reference's, same structure."""
        if self._static is None:
            p = self.parameterization
            arrays, static = eqx.partition(p.reference, eqx.is_inexact_array)
            b = jax.ShapeDtypeStruct((p.size,), jnp.float64)
            traced = jax.eval_shape(lambda x: self.arrays(p._stages, x), b)
            if jax.tree_util.tree_structure(traced) != jax.tree_util.tree_structure(arrays):
                model = p._forward(p.zeros())[0]  # pragma: no cover - a stage that changes the structure
                static = eqx.partition(model, eqx.is_inexact_array)[1]
            self._static = static
        return self._static

    def combine(self, arrays):
        return eqx.combine(arrays, self.static())

    def varying(self):
        """A pytree like `arrays` of bools: whether each leaf depends on b at all.

        Found once from the traced stage (a dependency walk over its jaxpr,
        conservative through nested calls).  Leaves that do not depend on b
        (p-curves without re-trimming, faces that never move) are held
        constant in stage 2's derivatives: no tangent pushed through them,
        no cotangent pulled back into them.
        """
        if self._varying is None:
            p = self.parameterization
            b = jax.ShapeDtypeStruct((p.size,), jnp.float64)
            closed = jax.make_jaxpr(lambda x: jax.tree_util.tree_leaves(self.arrays(p._stages, x)))(b)
            flags = _depends_on_inputs(closed.jaxpr)
            treedef = jax.tree_util.tree_structure(jax.eval_shape(lambda x: self.arrays(p._stages, x), b))
            self._varying = jax.tree_util.tree_unflatten(treedef, flags)
        return self._varying

    def compiled(self, kind: str) -> Callable:
        fn = self._compiled.get(kind)
        if fn is not None:
            return fn
        self.static()
        f = self.arrays
        if kind == "value":
            fn = eqx.filter_jit(f)
        elif kind == "checked":
            fn = eqx.filter_jit(self.checked)
        elif kind == "jvp":
            fn = eqx.filter_jit(lambda s, b, db: jax.jvp(lambda x: f(s, x), (b,), (db,)))
        elif kind == "jacobian":
            fn = eqx.filter_jit(lambda s, b: jax.jacfwd(lambda x: f(s, x))(b))
        elif kind == "linearize":
            fn = eqx.filter_jit(lambda s, b: jax.vjp(lambda x: f(s, x), b))
        else:  # pragma: no cover - internal
            raise AssertionError(kind)
        self._compiled[kind] = fn
        return fn


class _Output:
    """One named output: ``fn(stages, arrays, b)``, whether it needs the model, its shape."""

    def __init__(self, fn: Callable, needs_model: bool):
        self.fn = fn
        self.needs_model = needs_model
        self.shape: tuple[int, ...] | None = None
        self.compiled: dict[str, Callable] = {}


class OutputSet:
    """Named outputs of a `Parameterization`, sharing one morphed model per b.

    Args:
        parameterization: the `Parameterization`.
        outputs: ``{name: spec}``; a spec is ``"surface_nodes"``,
            ``"volume_nodes"``, ``"control_points"``, a `ProjectedGrid`
            (`ProjectedCurveGrid`) projected onto ``parameterization.reference``
            (see `add_point_set`), or a callable of the morphed model
            returning an array (a geometric constraint).

    Outputs keep their shapes (``(N, 3)`` for nodes); `shape` gives them.
    More outputs can be added later (`add`, `add_point_set`): compiled
    functions are per output, nothing is recompiled.
    """

    def __init__(self, parameterization: Parameterization, outputs: Mapping[str, object] | None = None):
        if not isinstance(parameterization, Parameterization):
            raise ValueError(f"parameterization must be a Parameterization, got "
                             f"{type(parameterization).__name__}")
        self.parameterization = parameterization
        self._outputs: dict[str, _Output] = {}
        self._model = _ModelStage.of(parameterization)
        for name, spec in (outputs or {}).items():
            self.add(name, spec)

    # -- outputs -------------------------------------------------------------------------

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._outputs)

    def __contains__(self, name: str) -> bool:
        return name in self._outputs

    def add(self, name: str, spec) -> None:
        """Add (or replace) the output ``name`` (see the class for the specs)."""
        p = self.parameterization
        if not isinstance(name, str) or not name:
            raise ValueError(f"output names must be non-empty strings, got {name!r}")
        if isinstance(spec, str):
            if spec not in _KINDS:
                raise ValueError(f"outputs[{name!r}]: must be one of {_KINDS}, a projected grid or a "
                                 f"callable of the morphed model, got {spec!r}")
            p._check_output(spec)
            if spec == "surface_nodes":
                def fn(stages, arrays, b):
                    return p._nodes(self._combine(arrays))
            elif spec == "volume_nodes":
                grid_nodes = np.asarray(p.surface_grid.nodes)

                def fn(stages, arrays, b):
                    return stages.volume(p._nodes(self._combine(arrays)) - jnp.asarray(grid_nodes))
            else:
                def fn(stages, arrays, b):
                    return p._control_points(self._combine(arrays))
            out = _Output(fn, True)
        elif isinstance(spec, (ProjectedGrid, ProjectedCurveGrid)):
            grid = p._grid(spec, {})

            def fn(stages, arrays, b):
                model = self._combine(arrays)
                return grid.update(model) if p.is_curves else grid.update(model, adapt=p._adapt)
            out = _Output(fn, True)
        elif callable(spec):
            def fn(stages, arrays, b):
                return jnp.asarray(spec(self._combine(arrays)), dtype=jnp.float64)
            out = _Output(fn, True)
        else:
            raise ValueError(f"outputs[{name!r}]: expected {_KINDS}, a projected grid or a callable, "
                             f"got {type(spec).__name__}")
        if isinstance(spec, str) or callable(spec):  # one compiled set per spec and parameterization
            out.compiled = p._compiled.setdefault(("output_set", spec), {})
        self._outputs[name] = out

    def add_point_set(self, name: str, points: ArrayLike, *, follow: str = "surface",
                      grid_options: dict | None = None) -> None:
        """Add a point set (an (N, dim) array of fixed points) as the output ``name``.

        Args:
            name: the output's name.
            points: the points on the reference model.
            follow: ``"surface"``: the points are projected once onto the
                reference model (`jaxmorph.project_surface_grid`, with
                ``grid_options``) and re-evaluated on the morphed,
                repaired, re-trimmed model, like the surface grid (points
                of a CFD or structural surface mesh); ``"morph"``: the points
                are moved by the RBF morph itself (``design.morph``), for
                points off the surface (structural nodes inside a wing).
        """
        p = self.parameterization
        points = np.asarray(points, dtype=np.float64)
        dim = p.design.morph.dimension
        if points.ndim != 2 or points.shape[1] != dim or points.shape[0] == 0:
            raise ValueError(f"points must have shape (N, {dim}), got {points.shape}")
        if follow == "surface":
            self.add(name, p._grid(points, dict(grid_options or {})))
        elif follow == "morph":
            if grid_options:
                raise ValueError("grid_options: only for follow='surface'")
            fixed = jnp.asarray(points)

            def fn(stages, arrays, b):
                return p.design.morph(fixed, p.design.displacements(b)).points
            self._outputs[name] = _Output(fn, False)
        else:
            raise ValueError(f"follow must be 'surface' or 'morph', got {follow!r}")

    def shape(self, name: str) -> tuple[int, ...]:
        """The shape of output ``name`` (traced once, nothing is computed)."""
        out = self._get(name)
        if out.shape is None:
            self._ensure_static()
            b = jax.ShapeDtypeStruct((self.parameterization.size,), jnp.float64)
            arrays = jax.eval_shape(lambda x: self._model.arrays(self.parameterization._stages, x), b)
            out.shape = tuple(jax.eval_shape(lambda a, x: out.fn(self.parameterization._stages, a, x),
                                             arrays, b).shape)
        return out.shape

    def _get(self, name: str) -> _Output:
        try:
            return self._outputs[name]
        except KeyError:
            raise ValueError(f"no output {name!r}; the outputs are {list(self._outputs)}") from None

    def _names(self, names) -> tuple[str, ...]:
        if names is None:
            return self.names
        names = (names,) if isinstance(names, str) else tuple(names)
        for n in names:
            self._get(n)
        return names

    # -- stage 1 (shared by every OutputSet of one Parameterization) -----------------------

    def _combine(self, arrays):
        return self._model.combine(arrays)

    def _ensure_static(self):
        self._model.static()

    def _stage(self, kind: str) -> Callable:
        return self._model.compiled(kind)

    def _stage2(self, name: str, kind: str) -> Callable:
        out = self._get(name)
        fn = out.compiled.get(kind)
        if fn is not None:
            return fn
        self._ensure_static()
        f = out.fn
        mask = self._model.varying() if out.needs_model else None

        def split(a):
            """(varying, constant) leaves of the model arrays (all varying for outputs of b only)."""
            return (a, None) if mask is None else eqx.partition(a, mask)

        def join(var, const):
            return var if mask is None else eqx.combine(var, const)

        if kind == "value":
            fn = eqx.filter_jit(f)
        elif kind == "jvp":
            def jvp(s, a, b, da, db):
                var, const = split(a)
                return jax.jvp(lambda x, y: f(s, join(x, const), y), (var, b), (split(da)[0], db))[1]
            fn = eqx.filter_jit(jvp)
        elif kind == "jacobian":
            def jac(s, a, b, ja):
                var, const = split(a)
                eye = jnp.eye(b.shape[0], dtype=b.dtype)
                push = jax.vmap(lambda ta, tb: jax.jvp(lambda x, y: f(s, join(x, const), y), (var, b),
                                                       (ta, tb))[1], in_axes=(-1, -1), out_axes=-1)
                return push(split(ja)[0], eye)
            fn = eqx.filter_jit(jac)
        elif kind == "linearize":
            def lin(s, a, b):
                var, const = split(a)
                y, pull = jax.vjp(lambda x, yb: f(s, join(x, const), yb), var, b)
                if mask is None:
                    return y, pull
                zeros = jax.tree_util.tree_map(jnp.zeros_like, const)
                return y, jax.tree_util.Partial(_fill_pull, pull, zeros)
            fn = eqx.filter_jit(lin)
        else:  # pragma: no cover - internal
            raise AssertionError(kind)
        out.compiled[kind] = fn
        return fn

    # -- values and derivatives -------------------------------------------------------------

    def values(self, b: ArrayLike, names=None) -> dict[str, Array]:
        """``{name: output at b}`` for ``names`` (default: all); the model is computed once."""
        p = self.parameterization
        b = p._b(b)
        names = self._names(names)
        arrays = self._model.check(p._stages, b) if any(self._outputs[n].needs_model for n in names) \
            else None
        return {n: self._stage2(n, "value")(p._stages, arrays, b) for n in names}

    def jvp(self, b: ArrayLike, db: ArrayLike, names=None) -> dict[str, Array]:
        """``{name: (dx/db) db}``: stage 1's tangent once, then each requested output's."""
        p = self.parameterization
        b, db = p._b(b), p._b(db, "db")
        names = self._names(names)
        arrays = tangent = None
        if any(self._outputs[n].needs_model for n in names):
            self._model.ensure_checked(p._stages, b)
            arrays, tangent = self._stage("jvp")(p._stages, b, db)
        return {n: self._stage2(n, "jvp")(p._stages, arrays, b, tangent, db) for n in names}

    def jacobian(self, b: ArrayLike, names=None) -> dict[str, Array]:
        """``{name: dx/db}``, each of shape ``shape(name) + (n_dof,)`` (stage 1 by ``jax.jacfwd`` once)."""
        p = self.parameterization
        b = p._b(b)
        names = self._names(names)
        arrays = columns = None
        if any(self._outputs[n].needs_model for n in names):
            arrays = self._model.check(p._stages, b)
            columns = self._stage("jacobian")(p._stages, b)
        return {n: self._stage2(n, "jacobian")(p._stages, arrays, b, columns) for n in names}

    def linearize(self, b: ArrayLike) -> Linearization:
        """Stage 1's forward pass at b with its residuals kept, for any number of `Linearization.vjp`."""
        p = self.parameterization
        b = p._b(b)
        self._model.ensure_checked(p._stages, b)
        arrays, pullback = self._stage("linearize")(p._stages, b)
        return Linearization(self, b, arrays, pullback)


class Linearization:
    """An `OutputSet` linearized at one b (see `OutputSet.linearize`).

    Attributes:
        b: the design vector.
        arrays: the array leaves of the morphed model at b.
        pulled: how many times each output was pulled back (the outputs whose
            seeds were given), for checks that an output was not evaluated.
    """

    def __init__(self, output_set: OutputSet, b: Array, arrays, pullback):
        self.output_set = output_set
        self.b = b
        self.arrays = arrays
        self._pullback = pullback
        self._outputs: dict[str, tuple[Array, object]] = {}
        self.pulled: dict[str, int] = {}

    def values(self, names=None) -> dict[str, Array]:
        """The outputs at b from the kept model (stage 2 only)."""
        s = self.output_set
        names = s._names(names)
        p = s.parameterization
        return {n: s._stage2(n, "value")(p._stages, self.arrays, self.b) for n in names}

    def vjp(self, cotangents: Mapping[str, ArrayLike]) -> Array:
        r"""$\sum_j (\partial x_j/\partial b)^T \bar x_j$ for the given ``{name: seed}``, shape (n_dof,).

        Only the named outputs are evaluated (each linearized once at this b);
        stage 1's backward pass runs once, and not at all when no named output
        depends on the model.
        """
        s = self.output_set
        p = s.parameterization
        total_model = None
        total_b = jnp.zeros_like(self.b)
        for name, seed in cotangents.items():
            out = s._get(name)
            if name not in self._outputs:
                self._outputs[name] = s._stage2(name, "linearize")(p._stages, self.arrays, self.b)
            value, pullback = self._outputs[name]
            seed = jnp.asarray(seed, dtype=jnp.float64)
            if seed.shape != value.shape:
                seed = seed.reshape(value.shape)
            d_model, d_b = _pull_both(pullback, seed)
            self.pulled[name] = self.pulled.get(name, 0) + 1
            total_b = total_b + d_b
            if out.needs_model:
                total_model = _add(total_model, d_model)
        if total_model is not None:
            total_b = total_b + _pull(self._pullback, total_model)
        return total_b


@jax.jit
def _pull_both(pullback, cotangent):
    return pullback(cotangent)
