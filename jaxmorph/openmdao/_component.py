r"""`GeometryComponent`: a `Parameterization` as an OpenMDAO explicit component.

Inputs are the design variables, one input per named group of DoFs; outputs
are the surface-grid nodes (flat, ``x_aero0``-style names), optionally the
volume-grid nodes and control points, point sets, and every geometric
constraint's value.  All outputs are computed from one morphed model per
design (`jaxmorph.design.OutputSet`).

Derivatives, chosen by ``derivatives=``:

* ``"dense"``: ``compute_partials`` fills every sub-Jacobian from
  ``jax.jacfwd`` (one batched forward pass through the morph and the
  repairs, each output pushed over the tangents);
* ``"matrix_free"``: ``compute_jacvec_product``: forward mode is one
  ``jax.jvp``; reverse mode pulls back through the outputs whose seeds are
  non-zero only, then once through the morph and the repairs, whose forward
  pass ``compute`` ran with its residuals kept (`OutputSet.linearize`).  So
  reverse mode with only a constraint's seed non-zero never evaluates the
  surface grid: it costs about one constraint evaluation.

OpenMDAO passes only the variables relevant to the current solve in
``d_inputs`` / ``d_outputs`` (``name in d_outputs``); a seed is treated as
non-zero if any of its entries is.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax.numpy as jnp
import numpy as np
import openmdao.api as om

from ..design import OutputSet, Parameterization

__all__ = ["GeometryComponent"]

_KINDS = ("surface_nodes", "volume_nodes", "control_points")
_MODES = ("dense", "matrix_free")


def _groups(groups, n: int) -> dict[str, np.ndarray]:
    """``{name: DoF indices}`` from the ``groups`` option (disjoint, in range)."""
    if groups is None:
        return {"b": np.arange(n)}
    if not isinstance(groups, Mapping) or not groups:
        raise ValueError(f"groups must be a non-empty mapping of input names to DoF indices, got {groups!r}")
    out, seen = {}, set()
    for name, index in groups.items():
        if isinstance(index, slice):
            idx = np.arange(n)[index]
        else:
            idx = np.atleast_1d(np.asarray(index))
            if idx.dtype.kind not in "iu":
                raise ValueError(f"groups[{name!r}]: DoF indices must be integers, got {index!r}")
        if idx.size == 0:
            raise ValueError(f"groups[{name!r}]: no DoF")
        if idx.min() < 0 or idx.max() >= n:
            raise ValueError(f"groups[{name!r}]: DoF index out of range (the design has {n} DoFs)")
        twice = seen & set(idx.tolist())
        if twice or len(set(idx.tolist())) != idx.size:
            raise ValueError(f"groups[{name!r}]: DoF {sorted(twice) or idx.tolist()} in more than one place")
        seen |= set(idx.tolist())
        out[str(name)] = idx.astype(int)
    return out


class GeometryComponent(om.ExplicitComponent):
    """An OpenMDAO `ExplicitComponent` over a `jaxmorph.Parameterization`.

    Args:
        parameterization: the `Parameterization` (b -> model -> grids).
        outputs: the grid outputs: a name for the surface nodes (``"x_aero0"``,
            the default when the parameterization has a surface grid), or
            ``{name: kind}`` with kinds ``"surface_nodes"``,
            ``"volume_nodes"``, ``"control_points"``.  Each output is flat
            (``3 N`` entries, node after node, x y z).
        constraints: ``{name: callable}``: functions of the morphed model
            (a `BRep`, or the tuple of curves) returning an array, e.g.
            ``lambda m: jaxmorph.design.volume(m)``; each becomes an output
            of that shape.
        groups: ``{input name: DoF indices}`` (a list, an array or a slice):
            one input per group; DoFs in no group stay at 0.  Default: one
            input ``"b"`` holding every DoF.
        derivatives: ``"dense"`` (``compute_partials``) or
            ``"matrix_free"`` (``compute_jacvec_product``).
        **kwargs: OpenMDAO component options.

    The design variables' bounds (`jaxmorph.Dof` ``lower`` / ``upper``) are
    given by `design_var_options`, and `add_design_vars` passes them to a
    group's ``add_design_var``.  b is already scaled (``Dof.scale`` is the
    displacement per unit of b), so the optimizer sees O(1) variables.

    Attributes:
        output_set: the `jaxmorph.design.OutputSet` the outputs come from.
        counts: ``{"compute", "partials", "jvp", "vjp"}`` call counts, and
            ``pulled``: how many reverse products pulled back through each
            output (an output whose seed was zero is not pulled back).
    """

    def __init__(self, parameterization: Parameterization, *, outputs=None,
                 constraints: Mapping[str, Callable] | None = None, groups=None,
                 derivatives: str = "dense", **kwargs):
        super().__init__(parameterization=parameterization, outputs=outputs, constraints=constraints,
                         groups=groups, derivatives=derivatives, **kwargs)
        if derivatives not in _MODES:
            raise ValueError(f"derivatives must be one of {_MODES}, got {derivatives!r}")
        p = parameterization
        if not isinstance(p, Parameterization):
            raise ValueError(f"parameterization must be a Parameterization, got {type(p).__name__}")
        if outputs is None:
            outputs = {"x_aero0": "surface_nodes"} if p.surface_grid is not None else {}
        elif isinstance(outputs, str):
            outputs = {outputs: "surface_nodes"}
        if not isinstance(outputs, Mapping):
            raise ValueError(f"outputs must be a name or a mapping of names to kinds, got {outputs!r}")
        for name, kind in outputs.items():
            if kind not in _KINDS:
                raise ValueError(f"outputs[{name!r}] must be one of {_KINDS}, got {kind!r}")
        constraints = dict(constraints or {})
        for name, fn in constraints.items():
            if not callable(fn):
                raise ValueError(f"constraints[{name!r}] must be a callable of the morphed model")
            if name in outputs:
                raise ValueError(f"constraints[{name!r}]: the name is already an output")
        self.groups = _groups(groups, p.size)
        clash = set(self.groups) & (set(outputs) | set(constraints))
        if clash:
            raise ValueError(f"groups: {sorted(clash)} are also output names")
        self.parameterization = p
        self.output_set = OutputSet(p, {**outputs, **constraints})
        self._grid_outputs = dict(outputs)
        self._constraints = tuple(constraints)
        self._linearization = None
        self.counts = {"compute": 0, "partials": 0, "jvp": 0, "vjp": 0}

    def initialize(self):
        self.options.declare("parameterization", recordable=False,
                             desc="the jaxmorph.Parameterization (b -> model -> grids)")
        self.options.declare("outputs", default=None, recordable=False,
                             desc="surface-node output name, or {name: kind}")
        self.options.declare("constraints", default=None, recordable=False,
                             desc="{name: callable of the morphed model}")
        self.options.declare("groups", default=None, recordable=False, desc="{input name: DoF indices}")
        self.options.declare("derivatives", default="dense", values=_MODES,
                             desc="'dense' (compute_partials) or 'matrix_free' (compute_jacvec_product)")

    # -- description -------------------------------------------------------------------

    @property
    def output_names(self) -> tuple[str, ...]:
        """The OpenMDAO outputs, in order (grid outputs, point sets, constraints)."""
        return self.output_set.names

    @property
    def constraint_names(self) -> tuple[str, ...]:
        return self._constraints

    def design_var_options(self, name: str) -> dict:
        """``add_design_var`` keywords of input ``name``: its DoFs' bounds (None where unbounded)."""
        if name not in self.groups:
            raise ValueError(f"no design-variable input {name!r}; the inputs are {list(self.groups)}")
        lower, upper = (np.asarray(a)[self.groups[name]] for a in self.parameterization.bounds)
        return {"lower": None if np.all(np.isneginf(lower)) else lower,
                "upper": None if np.all(np.isposinf(upper)) else upper}

    def dof_scales(self, name: str) -> np.ndarray:
        """The handle displacement per unit of b of each DoF of input ``name`` (``Dof.scale``)."""
        dofs = self.parameterization.design.dofs
        return np.array([dofs[k].scale for k in self.groups[name]])

    def add_design_vars(self, group: om.Group, prefix: str = "", **kwargs) -> None:
        """Call ``group.add_design_var(prefix + name, lower=..., upper=..., **kwargs)`` for every input."""
        for name in self.groups:
            group.add_design_var(prefix + name, **{**self.design_var_options(name), **kwargs})

    # -- OpenMDAO set-up ---------------------------------------------------------------

    def setup(self):
        self.matrix_free = self.options["derivatives"] == "matrix_free"
        for name, idx in self.groups.items():
            self.add_input(name, val=np.zeros(idx.size), desc=f"design variables (DoFs {idx.tolist()})")
        for name in self.output_set.names:
            self._add_output(name)

    def _add_output(self, name: str, **kwargs):
        shape = self.output_set.shape(name)
        self.add_output(name, val=np.zeros(int(np.prod(shape))), **kwargs)

    def setup_partials(self):
        if self.options["derivatives"] == "dense":
            for name in self.output_set.names:
                self.declare_partials(name, list(self.groups))

    # -- evaluation ----------------------------------------------------------------------

    def _design(self, inputs) -> np.ndarray:
        b = np.zeros(self.parameterization.size)
        for name, idx in self.groups.items():
            b[idx] = inputs[name]
        return b

    def _linearized(self, b: np.ndarray):
        lin = self._linearization
        if lin is None or not np.array_equal(np.asarray(lin.b), b):
            lin = self._linearization = self.output_set.linearize(b)
        return lin

    def _active(self) -> tuple[str, ...]:
        """The output-set names that are outputs of this component."""
        return self.output_set.names

    def _values(self, b: np.ndarray) -> dict:
        if self.matrix_free:
            return self._linearized(b).values(self._active())
        return self.output_set.values(b, self._active())

    def compute(self, inputs, outputs):
        self.counts["compute"] += 1
        for name, value in self._values(self._design(inputs)).items():
            outputs[name] = np.asarray(value).reshape(-1)

    def compute_partials(self, inputs, partials):
        self.counts["partials"] += 1
        n = self.parameterization.size
        for name, jac in self.output_set.jacobian(self._design(inputs), self._active()).items():
            jac = np.asarray(jac).reshape(-1, n)
            for group, idx in self.groups.items():
                partials[name, group] = jac[:, idx]

    def compute_jacvec_product(self, inputs, d_inputs, d_outputs, mode):
        b = self._design(inputs)
        names = [n for n in self._active() if n in d_outputs]
        if not names:
            return
        if mode == "fwd":
            db = np.zeros(self.parameterization.size)
            for group, idx in self.groups.items():
                if group in d_inputs:
                    db[idx] = d_inputs[group]
            if not np.any(db):
                return
            self.counts["jvp"] += 1
            for name, value in self.output_set.jvp(b, db, names).items():
                d_outputs[name] += np.asarray(value).reshape(-1)
            return
        groups = [g for g in self.groups if g in d_inputs]
        seeds = {n: jnp.asarray(d_outputs[n]) for n in names if np.any(d_outputs[n])}
        if not groups or not seeds:
            return
        self.counts["vjp"] += 1
        db = np.asarray(self._linearized(b).vjp(seeds))
        for group in groups:
            d_inputs[group] += db[self.groups[group]]

    @property
    def pulled(self) -> dict[str, int]:
        """Per output, how many reverse products at the current linearization pulled back through it."""
        return dict(self._linearization.pulled) if self._linearization is not None else {}
