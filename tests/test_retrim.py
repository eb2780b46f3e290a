"""Re-trimming: junctions of a morphed wing with a fixed fuselage, of a morphed blade with hub and shroud.

References: both surfaces evaluated at the solved parameters, OpenCASCADE's
own section of the morphed and the fixed surface (``BRepAlgoAPI_Section``)
and its point projection, the STEP round trip checked by OCC, and central
finite differences for the derivatives.  The models are built by the
example scripts.
"""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from example_loader import load_example
from jax_checks import batched_lapack_calls
from occ_reference import occ_curve_d0, occ_surface_d0, occ_surface_d1
from OCP.BRep import BRep_Tool
from OCP.BRepAlgoAPI import BRepAlgoAPI_Section
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
from OCP.GeomAPI import GeomAPI_ProjectPointOnCurve, GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Pnt
from OCP.TopAbs import TopAbs_EDGE
from OCP.TopExp import TopExp_Explorer
from OCP.TopoDS import TopoDS

import jaxmorph as jm
from jaxmorph.io import brep_from_occ, check_step, curve_to_occ, read_step, surface_to_occ

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SEEDS = (0, 1, 2)


def _example(relative: str):
    return load_example(relative)


def _occ_g0(brep, edges=None, n: int = 401) -> dict[int, float]:
    """Per shared edge: the largest ``|C(t) - S_f(p_f(t))|`` over its coedges, evaluated by OCC."""
    edges = brep.shared_edges() if edges is None else edges
    out = {}
    for i in edges:
        e = brep.edges[i]
        t = np.linspace(*e.range, n)
        x = occ_curve_d0(curve_to_occ(e.curve), t)
        gaps = []
        for ref in e.coedges:
            uv = occ_curve_d0(curve_to_occ(brep.coedge(ref).pcurve), t)
            on = occ_surface_d0(surface_to_occ(brep.faces[ref.face].surface), uv[:, 0], uv[:, 1])
            gaps.append(np.linalg.norm(on - x, axis=1).max())
        out[i] = float(max(gaps))
    return out


def _faces_where(brep, keep):
    return [i for i, f in enumerate(brep.faces) if keep(np.asarray(f.surface.control_points).reshape(-1, 3))]


class Case:
    """A model, its Retrim, a morph of its deformable faces and the shared jitted calls."""

    def __init__(self, name, brep, deformable, handles, kernel, sigma, chord):
        self.name = name
        self.brep = brep
        self.deformable = deformable
        self.fixed = [i for i in range(len(brep.faces)) if i not in deformable]
        self.retrim = jm.Retrim(brep, self.fixed)
        self.reference = self.retrim.reference
        self.diag = float(self.reference.diagonal)
        self.handles = np.asarray(handles, dtype=np.float64)
        self.morph = jm.MultiStepMorph([jm.MorphStep(self.handles, kernel, sigma)])
        self.chord = chord
        self.call = eqx.filter_jit(lambda rt, m: (rt(m), rt.intersection(m)))
        self._runs = {}

    def morphed(self, seed: int, amplitude: float = 0.05):
        """Random handle moves, each component up to ``amplitude`` times the chord."""
        rng = np.random.default_rng(seed)
        d = rng.uniform(-1.0, 1.0, size=self.handles.shape) * amplitude * self.chord
        return jm.morph_brep(self.reference, self.morph, [d], deformable=self.deformable)

    def run(self, seed: int):
        if seed not in self._runs:
            m = self.morphed(seed)
            out, points = self.call(self.retrim, m)
            self._runs[seed] = (m, out, points)
        return self._runs[seed]


@pytest.fixture(scope="module")
def wing():
    brep = brep_from_occ(_example("wing_body/make_wing_body.py").wing_body().wrapped, name="wing-body")
    wing_faces = _faces_where(brep, lambda p: p[:, 1].min() > -1e-9)  # the wing lies at y >= 0
    # a Wendland morph around the root (support 1.8): the tip row (y = 3) and the planar tip cap
    # stay where they are, so every gap left in the model is the re-trimming's
    handles = [[0.0, 0.35, 0.0], [1.0, 0.35, 0.0], [0.5, 0.0, 0.0], [0.25, 1.0, 0.03], [0.95, 1.0, 0.03]]
    return Case("wing-body", brep, wing_faces, handles, "wendland_c2", 1.8, chord=1.0)


@pytest.fixture(scope="module")
def stator():
    brep = brep_from_occ(_example("compressor_stator/make_stator.py").stator().wrapped, name="stator")
    blade = _faces_where(brep, lambda p: np.abs(p[:, 1]).max() < 0.2)  # hub and shroud rings are wider
    handles = [[0.0, 0.0, z] for z in (0.5, 0.7, 0.9)] + [[0.26, 0.07, z] for z in (0.5, 0.7, 0.9)]
    return Case("stator", brep, blade, handles, "inverse_multiquadric", 0.5, chord=0.3)


@pytest.fixture(params=["wing", "stator"])
def case(request):
    return request.getfixturevalue(request.param)


# -- the models ---------------------------------------------------------------------------


def test_models_and_junctions(wing, stator):
    # the fuselage: one fixed face, with an inner loop where the wing (skin, strip) enters it
    assert {j.face_b for j in wing.retrim.junctions} == set(wing.fixed)
    assert [len(wing.brep.faces[f].loops) for f in wing.fixed] == [2]
    assert len(wing.deformable) == 3 and len(wing.retrim.junctions) == 2
    # hub and shroud: two fixed faces, each with an inner loop around the blade
    fixed = sorted({j.face_b for j in stator.retrim.junctions})
    assert len(fixed) == 2 and [len(stator.brep.faces[f].loops) for f in fixed] == [2, 2]
    assert len(stator.deformable) == 2 and len(stator.retrim.junctions) == 4
    # the blade's trailing-edge lines run from the hub to the shroud: both their ends move
    assert [n.moving for n in stator.retrim.neighbours] == [(True, True)] * 2


def test_deformable_surfaces_extend_past_the_fixed_ones(case):
    """The modelling rule: beyond the junction, the untrimmed deformable surface crosses the fixed one."""
    rt, ref = case.retrim, case.reference
    for j in rt.junctions:
        sa = surface_to_occ(ref.faces[j.face_a].surface)
        y = np.asarray(j.y0)[1:-1:10]
        q = 1 - "uv".index(j.marching)  # the coordinate that crosses the junction
        lo, hi = ref.faces[j.face_a].surface.domain[q]
        # the face's kept side: where its other edges' p-curves are
        others = [co.pcurve for lp in ref.faces[j.face_a].loops for co in lp.coedges if co.edge != j.edge]
        kept = np.mean([occ_curve_d0(curve_to_occ(pc), np.linspace(*pc.domain, 5))[:, q].mean()
                        for pc in others])
        far = lo if kept > y[:, q].mean() else hi
        assert abs(far - y[:, q]).min() > 0.05 * (hi - lo)

        def at(value, y=y, q=q, sa=sa):
            uv = y[:, :2].copy()
            uv[:, q] = value
            return occ_surface_d0(sa, uv[:, 0], uv[:, 1])

        on = at(y[:, q])
        beyond, inside = at(far), at(0.5 * (y[:, q] + kept))
        d = occ_surface_d1(surface_to_occ(ref.faces[j.face_b].surface), y[:, 2], y[:, 3])
        normal = np.cross(d[:, 1], d[:, 2])
        side_far = np.sum((beyond - on) * normal, axis=1)
        side_in = np.sum((inside - on) * normal, axis=1)
        assert np.all(side_far * side_in < 0), f"edge {j.edge}: the far side does not cross the fixed face"
        # room for the morphs below: the surface runs on for more than 5% of the chord
        assert np.linalg.norm(beyond - on, axis=1).min() > 0.05 * case.chord


# -- random morphs ------------------------------------------------------------------------


def _occ_projection_distance(surface, points) -> float:
    occ = surface_to_occ(surface)
    worst = 0.0
    for p in points:
        proj = GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, p)), occ)
        assert proj.NbPoints() > 0
        worst = max(worst, proj.LowerDistance())
    return worst


@pytest.mark.parametrize("seed", SEEDS)
def test_new_intersection_lies_on_both_surfaces(case, seed):
    m, out, points = case.run(seed)
    tol = 1e-8 * case.diag
    moved = on_both = projected = 0.0
    _, before = case.call(case.retrim, case.reference)
    for jp, j, j0 in zip(points, case.retrim.junctions, before):
        sa, sb = out.faces[j.face_a].surface, out.faces[j.face_b].surface
        xa = occ_surface_d0(surface_to_occ(sa), jp.uv[:, 0], jp.uv[:, 1])
        xb = occ_surface_d0(surface_to_occ(sb), jp.st[:, 0], jp.st[:, 1])
        assert np.abs(xa - xb).max() <= tol
        assert np.abs(xa - np.asarray(jp.points)).max() <= tol
        on_both = max(on_both, float(np.linalg.norm(xa - xb, axis=1).max()))
        moved = max(moved, float(np.abs(np.asarray(jp.points) - np.asarray(j0.points)).max()))
        # the fitted edge curve, between the sample points too, projected by OCC on both surfaces
        t = np.linspace(*out.edges[j.edge].range, 41)[1:-1]
        on_curve = occ_curve_d0(curve_to_occ(out.edges[j.edge].curve), t)
        for surface in (sa, sb):
            projected = max(projected, _occ_projection_distance(surface, on_curve))
    # every edge (junctions, trailing-edge lines and all others): curve on both faces' p-curves
    gaps = _occ_g0(out)
    d = case.diag
    print(f"\n{case.name} seed {seed}: junction moved {moved / d:.2e}, points on both surfaces "
          f"{on_both / d:.2e}, fitted curves projected by OCC {projected / d:.2e}, largest edge gap "
          f"{max(gaps.values()) / d:.2e} (of the diagonal)")
    assert projected <= tol
    assert moved > 1e-3 * d  # the morph did move the junctions
    assert max(gaps.values()) <= tol, gaps


@pytest.mark.parametrize("seed", SEEDS)
def test_surfaces_are_passed_through_bit_for_bit(case, seed):
    m, out, _ = case.run(seed)
    for f in range(len(m.faces)):
        a, b = m.faces[f].surface, out.faces[f].surface
        assert np.array_equal(np.asarray(a.control_points), np.asarray(b.control_points))
        assert (a.knots_u, a.knots_v) == (b.knots_u, b.knots_v)
        assert (a.weights is None and b.weights is None) or np.array_equal(np.asarray(a.weights),
                                                                             np.asarray(b.weights))
    for f in case.fixed:  # and the fixed ones are the reference's own
        assert np.array_equal(np.asarray(case.brep.faces[f].surface.control_points),
                              np.asarray(out.faces[f].surface.control_points))


def _patch(surface, uv, margin=0.1):
    """An untrimmed OCC face on the part of ``surface`` within ``margin`` (of its domain) of ``uv``."""
    box = []
    for k, (lo, hi) in enumerate(surface.domain):
        pad = margin * (hi - lo)
        box += [max(lo, float(uv[:, k].min()) - pad), min(hi, float(uv[:, k].max()) + pad)]
    return BRepBuilderAPI_MakeFace(surface_to_occ(surface), *box, 1e-7).Face()


def _section(surface_a, uv, surface_b, st):
    """OCC's intersection of the two surfaces near the junction (patches around it, for speed)."""
    fa, fb = _patch(surface_a, uv), _patch(surface_b, st)
    section = BRepAlgoAPI_Section(fa, fb, False)
    section.Approximation(True)
    section.Build()
    assert section.IsDone()
    return section.Shape()


def _distances(points, curves) -> np.ndarray:
    """Distance of each point to the nearest of ``curves`` ((Geom curve, first, last) each): the
    nearest perpendicular foot inside the range, or an end point.  (BRepExtrema_DistShapeShape
    returned 4e-5 where the foot was 4e-13 away, on a 2e-3 long section edge.)"""
    out = []
    for p in points:
        pnt = gp_Pnt(*map(float, p))
        best = np.inf
        for curve, first, last in curves:
            proj = GeomAPI_ProjectPointOnCurve(pnt, curve, first, last)
            if proj.NbPoints():
                best = min(best, proj.LowerDistance())
            best = min(best, pnt.Distance(curve.Value(first)), pnt.Distance(curve.Value(last)))
        out.append(best)
    return np.asarray(out)


@pytest.mark.parametrize("seed", SEEDS[:2])
def test_matches_the_occ_section(case, seed):
    _, out, points = case.run(seed)
    for j, jp in zip(case.retrim.junctions, points):
        shape = _section(out.faces[j.face_a].surface, np.asarray(jp.uv),
                         out.faces[j.face_b].surface, np.asarray(jp.st))
        sections, theirs = [], []
        ex = TopExp_Explorer(shape, TopAbs_EDGE)
        while ex.More():
            e = TopoDS.Edge_s(ex.Current())
            first, last = BRep_Tool.Range_s(e)
            curve = BRep_Tool.Curve_s(e, 0.0, 0.0)
            sections.append((curve, first, last))
            theirs += [curve.Value(t).Coord() for t in np.linspace(first, last, 60)]
            ex.Next()
        assert sections, f"edge {j.edge}: OCC found no intersection"
        ours = out.edges[j.edge].curve
        lo, hi = out.edges[j.edge].range
        to_ours = _distances(theirs, [(curve_to_occ(ours), lo, hi)]).max()
        to_theirs = _distances(occ_curve_d0(curve_to_occ(ours), np.linspace(lo, hi, 60)), sections).max()
        print(f"\n{case.name} seed {seed} edge {j.edge}: OCC section to ours {to_ours / case.diag:.2e}, "
              f"ours to the section {to_theirs / case.diag:.2e} (of the diagonal)")
        assert max(to_ours, to_theirs) <= 1e-6 * case.diag


def test_export_is_valid_and_reimports_with_the_same_topology(case, tmp_path):
    _, out, _ = case.run(SEEDS[0])
    path = jm.write_step(out, tmp_path / "retrimmed.step")
    check = check_step(path)
    assert check.valid
    assert check.counts == {k: out.counts[k] for k in check.counts}
    assert check.max_edge_tolerance <= 1e-7 * case.diag  # lengths are mm, as the model's
    back = read_step(path)
    assert back.counts == out.counts
    assert [len(f.loops) for f in back.faces] == [len(f.loops) for f in out.faces]
    gap = max(_occ_g0(back).values())
    print(f"\n{case.name}: STEP valid {check.valid}, {check.counts}, largest edge tolerance "
          f"{check.max_edge_tolerance:.2e} mm, re-imported: same counts, largest edge gap "
          f"{gap / case.diag:.2e} of the diagonal")
    assert gap <= 1e-7 * case.diag


# -- reference, errors, derivatives --------------------------------------------------------


def test_reference_junctions_are_recomputed_and_stable(wing):
    rt = wing.retrim
    edges = [j.edge for j in rt.junctions]
    before, after = _occ_g0(wing.brep, edges), _occ_g0(rt.reference, edges)
    for j in rt.junctions:
        assert after[j.edge] <= 1e-9 * wing.diag
        assert j.fit_error <= 1e-9
    print("\nreference junction gaps (of the diagonal), OCC's fuse -> re-trimmed: " + ", ".join(
        f"edge {e}: {before[e] / wing.diag:.1e} -> {after[e] / wing.diag:.1e}" for e in edges))
    assert before[edges[0]] > 1e-7 * wing.diag  # OCC's own intersection curve from the fuse
    # re-trimming the re-trimmed reference changes nothing but round-off
    again, _ = wing.call(rt, rt.reference)
    for j in rt.junctions:
        np.testing.assert_allclose(again.edges[j.edge].curve.control_points,
                                   rt.reference.edges[j.edge].curve.control_points, atol=1e-12)
    np.testing.assert_allclose(again.vertices, rt.reference.vertices, atol=1e-12)


def test_error_when_the_morphed_face_no_longer_reaches_the_fixed_one(wing):
    shifted = wing.reference
    for f in wing.deformable:  # the whole wing 0.5 outboard: its root leaves the fuselage
        pts = shifted.faces[f].surface.control_points
        shifted = eqx.tree_at(lambda b, f=f: b.faces[f].surface.control_points, shifted,
                              pts + jnp.array([0.0, 0.5, 0.0]))
    with pytest.raises(Exception, match=r"junction edge \d: the morphed face \d no longer reaches the "
                                        f"fixed face {wing.fixed[0]}"):
        jax.block_until_ready(wing.call(wing.retrim, shifted))


def test_error_when_the_deformable_faces_do_not_meet_at_a_junction_vertex(wing):
    strip = min(wing.retrim.junctions, key=lambda j: len(j.knots)).face_a  # the trailing-edge strip
    opened = eqx.tree_at(lambda b: b.faces[strip].surface.control_points, wing.reference,
                         wing.reference.faces[strip].surface.control_points + jnp.array([0.0, 0.0, 1e-3]))
    with pytest.raises(Exception, match=r"vertex \d: the junction edges \[\d, \d\] end apart from each "
                                        r"other: the deformable faces do not meet along edge \d"):
        jax.block_until_ready(wing.call(wing.retrim, opened))


def test_makes_no_batched_lapack_call(case):
    """The Newton solves are plain array operations (`jax_checks`: batched LAPACK kernels on the
    CPU can wait for each other forever)."""
    text = case.call.lower(case.retrim, case.morphed(0)).as_text()
    assert batched_lapack_calls(text) == []


def test_construction_errors(wing):
    with pytest.raises(ValueError, match="face 99 out of range"):
        jm.Retrim(wing.brep, [99])
    with pytest.raises(ValueError, match="no face named 'fuselage'"):
        jm.Retrim(wing.brep, "fuselage")
    with pytest.raises(ValueError, match="every face is fixed"):
        jm.Retrim(wing.brep, range(len(wing.brep.faces)))
    with pytest.raises(ValueError, match="no face selected"):
        jm.Retrim(wing.brep, [])
    with pytest.raises(ValueError, match="reference must be a BRep"):
        jm.Retrim(None, [0])


def test_jacobian_matches_central_differences(wing):
    rt = wing.retrim
    space = jm.DesignSpace(wing.morph, [jm.Dof(0, 0, "z", 0.05), jm.Dof(0, 1, "y", 0.05),
                                        jm.Dof(0, [3, 4], "x", 0.05), jm.Dof(0, 2, "z", 0.05)])

    def morphed(b):
        return jm.morph_brep(wing.reference, wing.morph, space.displacements(b), deformable=wing.deformable)

    def flat(out, points):
        pieces = [jp.points.reshape(-1) for jp in points]
        pieces += [out.edges[j.edge].curve.control_points.reshape(-1) for j in rt.junctions]
        pieces += [out.coedge(j.ref_b).pcurve.control_points.reshape(-1) for j in rt.junctions]
        return jnp.concatenate(pieces + [out.vertices.reshape(-1)])

    def outputs(b):
        m = morphed(b)
        return flat(rt(m), rt.intersection(m))

    b0 = jnp.array([0.3, -0.2, 0.5, 0.4])
    jac = np.asarray(jax.jit(jax.jacfwd(outputs))(b0))
    morph = jax.jit(morphed)

    def f(b):  # the shared compiled call
        return flat(*wing.call(rt, morph(b)))

    h = 1e-5
    fd = np.stack([(np.asarray(f(b0 + h * e)) - np.asarray(f(b0 - h * e))) / (2 * h) for e in np.eye(4)], 1)
    print(f"\njacfwd vs central differences: max |J| {np.abs(jac).max():.3e}, max difference "
          f"{np.abs(jac - fd).max():.1e} ({jac.shape[0]} outputs, {jac.shape[1]} DoFs)")
    assert np.abs(jac).max() > 1e-2
    np.testing.assert_allclose(jac, fd, atol=1e-8)


# -- with G0Repair -------------------------------------------------------------------------
#
# The order: morph G0Repair.reference, then G0 repair (built with ``fixed=``: the junction edges
# and every control point whose support reaches them are left to re-trimming), then Retrim.

# handles at mid span and just beyond the tip (a Wendland kernel is only C2 at its centre): the
# tip section bends, and the planar tip cap no longer meets it
OUTER_HANDLES = [[0.6, 2.2, 0.1], [0.55, 3.4, 0.12], [0.95, 3.4, 0.12]]


def _composed(rt, g0, m):
    repaired = g0(m)
    return rt(repaired), rt.intersection(repaired), repaired


class Composed:
    """G0Repair (junctions left to the Retrim of the ``wing`` case), a morph that also bends the tip."""

    def __init__(self, wing, gamma: str = "mean"):
        self.wing = wing
        # the cap refined to degree 4 meets the bent tip to ~2e-8 of the diagonal (degree 3: ~1e-7)
        self.g0 = jm.G0Repair(wing.reference, deformable=wing.deformable, fixed=wing.fixed, min_degree=4,
                              gamma=gamma)
        self.handles = np.concatenate([wing.handles, OUTER_HANDLES])
        self.morph = jm.MultiStepMorph([jm.MorphStep(self.handles, "wendland_c2", 1.8)])
        self.call = eqx.filter_jit(_composed)
        self._runs = {}

    def morphed(self, seed: int, tip: bool = True, amplitude: float = 0.05):
        """Random handle moves up to ``amplitude`` times the chord (``tip``: with the outer handles)."""
        morph, handles = (self.morph, self.handles) if tip else (self.wing.morph, self.wing.handles)
        d = np.random.default_rng(seed).uniform(-1.0, 1.0, size=handles.shape) * amplitude * self.wing.chord
        return jm.morph_brep(self.g0.reference, morph, [d], deformable=self.wing.deformable)

    def run(self, seed: int, tip: bool = True):
        if (seed, tip) not in self._runs:
            m = self.morphed(seed, tip)
            self._runs[seed, tip] = (m, *self.call(self.wing.retrim, self.g0, m))
        return self._runs[seed, tip]


@pytest.fixture(scope="module")
def composed(wing):
    return Composed(wing)


@pytest.fixture(scope="module")
def composed_weighted(wing):
    """As ``composed`` with ``gamma="weighted"``: the junction faces' frozen control points must
    stay out of its (larger) set of corrected points too."""
    return Composed(wing, gamma="weighted")


def test_g0_repair_leaves_the_junctions_to_retrim(wing, composed):
    g0, rt = composed.g0, wing.retrim
    assert set(g0.junction_edges) == {j.edge for j in rt.junctions}
    assert not set(g0.edges) & set(g0.junction_edges)
    # the skin and the trailing-edge strip have one span across the junction: every control point
    # reaches it, so they keep the morph; only the tip cap is repaired (and refined)
    strip_and_skin = {j.face_a for j in rt.junctions}
    shapes = {f: wing.reference.faces[f].surface.control_points.shape for f in strip_and_skin}
    assert dict(g0.left_to_retrim) == {f: s[0] * s[1] for f, s in shapes.items()}
    (cap,) = set(wing.deformable) - strip_and_skin
    assert g0.faces == (cap,) and [r.face for r in g0.report] == [cap] and g0.report[0].refined
    with pytest.raises(ValueError, match=r"fixed: faces \[0\] are also deformable"):
        jm.G0Repair(wing.reference, deformable=[0, 1], fixed=[0])
    with pytest.raises(ValueError, match="fixed: no face selected"):
        jm.G0Repair(wing.reference, deformable=wing.deformable, fixed=[])


@pytest.mark.parametrize("gamma, seed", [("mean", s) for s in SEEDS] + [("weighted", SEEDS[0])])
def test_composes_with_g0_repair(wing, request, gamma, seed):
    """morph -> G0 -> Retrim: the cap meets the bent tip, the junction is re-trimmed, every edge G0."""
    composed = request.getfixturevalue("composed" if gamma == "mean" else "composed_weighted")
    assert composed.g0.gamma == gamma
    m, out, points, repaired = composed.run(seed)
    d = wing.diag
    cap = composed.g0.faces[0]
    cap_edges = [i for i in m.shared_edges() if cap in m.edges[i].faces]
    before = _occ_g0(m, cap_edges)
    assert max(before.values()) >= 1e-5 * d  # the morph opened the cap's edges
    after, by_occ = jm.continuity(out), _occ_g0(out)  # OCC: 401 points on every edge
    on_both = 0.0
    for jp, j in zip(points, wing.retrim.junctions):
        sa, sb = out.faces[j.face_a].surface, out.faces[j.face_b].surface
        xa = occ_surface_d0(surface_to_occ(sa), jp.uv[:, 0], jp.uv[:, 1])
        xb = occ_surface_d0(surface_to_occ(sb), jp.st[:, 0], jp.st[:, 1])
        on_both = max(on_both, float(np.abs(xa - xb).max()), float(np.abs(xa - np.asarray(jp.points)).max()))
    print(f"\nmorph -> G0 ({gamma}) -> Retrim, seed {seed}: max G0 {after.max_g0_relative:.2e} (edge "
          f"{after.worst_g0().edge}; by OCC at 401 points per edge {max(by_occ.values()) / d:.2e}), "
          f"cap edges {max(before.values()) / d:.2e} -> {max(by_occ[i] for i in cap_edges) / d:.2e}, "
          f"junction on both surfaces {on_both / d:.2e} (of the diagonal)")
    assert after.max_g0_relative <= 1e-7, after.summary()
    assert max(by_occ.values()) <= 1e-7 * d, by_occ
    assert on_both <= 1e-8 * d
    for f in range(len(m.faces)):  # G0 moved only the cap; Retrim passes surfaces through
        same = np.array_equal(np.asarray(repaired.faces[f].surface.control_points),
                              np.asarray(m.faces[f].surface.control_points))
        assert same == (f != cap), f
        assert np.array_equal(np.asarray(out.faces[f].surface.control_points),
                              np.asarray(repaired.faces[f].surface.control_points))
    for f in wing.fixed:
        a, b = wing.brep.faces[f].surface, out.faces[f].surface
        assert np.array_equal(np.asarray(a.control_points), np.asarray(b.control_points))
        assert np.array_equal(np.asarray(a.weights), np.asarray(b.weights))
        assert (a.knots_u, a.knots_v) == (b.knots_u, b.knots_v)


@pytest.mark.parametrize("seed", SEEDS)
def test_composes_with_g0_repair_when_only_the_root_moves(wing, composed, seed):
    """The morph of the Retrim tests (tip row and cap stay): G0 leaves everything to Retrim."""
    m, out, _, repaired = composed.run(seed, tip=False)
    for a, b in zip(jax.tree_util.tree_leaves(m), jax.tree_util.tree_leaves(repaired)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    before, after = _occ_g0(m), _occ_g0(out)
    print(f"\nroot morph, seed {seed}: morph -> G0 -> Retrim: largest edge gap "
          f"{max(before.values()) / wing.diag:.2e} -> {max(after.values()) / wing.diag:.2e} of the diagonal "
          "(by OCC, 401 points per edge)")
    assert max(after.values()) <= 1e-8 * wing.diag, after


def test_composed_export_is_valid(wing, composed, tmp_path):
    _, out, _, _ = composed.run(SEEDS[0])
    path = jm.write_step(out, tmp_path / "repaired_retrimmed.step")
    check = check_step(path)
    assert check.valid and check.free_edges == 0
    assert check.counts == {k: out.counts[k] for k in check.counts}
    assert check.max_edge_tolerance <= 1e-7 * wing.diag
    back = read_step(path)
    assert back.counts == out.counts
    gap = max(_occ_g0(back).values())
    print(f"\nmorph -> G0 -> Retrim: STEP valid, largest edge tolerance {check.max_edge_tolerance:.2e} mm, "
          f"re-imported largest edge gap {gap / wing.diag:.2e} of the diagonal")
    assert gap <= 1e-7 * wing.diag


def test_composed_jacobian_matches_central_differences(wing, composed):
    rt, g0 = wing.retrim, composed.g0
    cap = g0.faces[0]
    space = jm.DesignSpace(composed.morph, [jm.Dof(0, 0, "z", 0.05), jm.Dof(0, 6, "z", 0.05),
                                            jm.Dof(0, [3, 4], "x", 0.05)])
    offset = np.random.default_rng(5).uniform(-1.0, 1.0, size=composed.handles.shape) * 0.03

    def morphed(b):
        d = space.displacements(b)[0] + offset
        return jm.morph_brep(g0.reference, composed.morph, [d], deformable=wing.deformable)

    def flat(out, points, repaired):
        pieces = [jp.points.reshape(-1) for jp in points]
        pieces += [out.edges[j.edge].curve.control_points.reshape(-1) for j in rt.junctions]
        pieces += [out.faces[cap].surface.control_points.reshape(-1), out.vertices.reshape(-1)]
        return jnp.concatenate(pieces)

    b0 = jnp.array([0.3, -0.4, 0.5])
    jac = np.asarray(jax.jit(jax.jacfwd(lambda b: flat(*_composed(rt, g0, morphed(b)))))(b0))
    morph = jax.jit(morphed)

    def f(b):  # the shared compiled call
        return np.asarray(flat(*composed.call(rt, g0, morph(b))))

    # G0 is linear in the control points, so the step can be large: the cap's least squares
    # amplifies round-off (to ~5e-12 in its control points), which dominates at h = 1e-5
    h = 1e-4
    fd = np.stack([(f(b0 + h * e) - f(b0 - h * e)) / (2 * h) for e in np.eye(3)], 1)
    relative = np.abs(jac - fd).max(0) / np.abs(jac).max(0)
    print(f"\nmorph -> G0 -> Retrim: jacfwd vs central differences (h = {h}): relative difference per DoF "
          + ", ".join(f"{r:.1e}" for r in relative) + f" ({jac.shape[0]} outputs)")
    assert np.all(np.abs(jac).max(0) > 1e-3)
    assert np.all(relative[:2] <= 1e-6)
    assert relative[2] <= 1e-5  # a small column (max ~8e-3): the cap's round-off weighs more
