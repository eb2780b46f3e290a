"""What `write_step` checks before it lets a file appear: OCC validity, counts, area and volume jumps.

A repair that distorts a face can still give a model that OpenCASCADE calls
valid (on the ONERA M6 domain STEP a trailing-edge strip's area grew from
0.0066 to 422,573 mm^2 while ``BRepCheck_Analyzer`` said valid), so the
written file is also compared with the model it was read from: a face whose
area changes by more than `AREA_FACTOR`, or a solid volume that changes by
more than `VOLUME_FACTOR`, is refused.  Shape optimization morphs change
areas and volumes by per cents, not by such factors.
"""

from __future__ import annotations

from OCP.BRepCheck import BRepCheck_Analyzer, BRepCheck_NoError
from OCP.BRepGProp import BRepGProp
from OCP.GProp import GProp_GProps
from OCP.IFSelect import IFSelect_ReturnStatus
from OCP.STEPControl import STEPControl_Reader
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SOLID, TopAbs_WIRE
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopTools import TopTools_IndexedMapOfShape

__all__ = ["AREA_FACTOR", "VOLUME_FACTOR", "written_problems"]

#: Largest accepted ratio (either way) of a face's area in the written file to the read model's.
AREA_FACTOR = 10.0
#: Largest accepted ratio (either way) of the solids' volume in the written file to the read model's.
VOLUME_FACTOR = 2.0


def _faces(shape) -> list:
    m = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_FACE, m)
    return [m.FindKey(i) for i in range(1, m.Size() + 1)]


def _area(face) -> float:
    props = GProp_GProps()
    BRepGProp.SurfaceProperties_s(face, props)
    return abs(float(props.Mass()))


def _volume(shape) -> float:
    m = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(shape, TopAbs_SOLID, m)
    if not m.Size():
        return 0.0
    props = GProp_GProps()
    BRepGProp.VolumeProperties_s(shape, props)
    return abs(float(props.Mass()))


def _invalid_faces(shape, faces) -> list[str]:
    """Per face that OCC rejects: its number and the statuses found on it, its wires and edges."""
    analyzer = BRepCheck_Analyzer(shape)
    if analyzer.IsValid():
        return []
    out = []
    for i, face in enumerate(faces):
        if BRepCheck_Analyzer(face).IsValid():
            continue
        found = set()
        for kind in (None, TopAbs_WIRE, TopAbs_EDGE):
            subs = [face] if kind is None else []
            if kind is not None:
                ex = TopExp_Explorer(face, kind)
                while ex.More():
                    subs.append(ex.Current())
                    ex.Next()
            for sub in subs:
                result = analyzer.Result(sub)
                if result is None:
                    continue
                for status in result.Status():
                    if status != BRepCheck_NoError:
                        found.add(str(status).split(".")[-1])
        out.append(f"face {i}: {', '.join(sorted(found)) or 'invalid'}")
    return out or ["the shape (not a single face): invalid"]


def written_problems(path: str, source, n_faces: int, unit_mm: float = 1.0) -> list[str]:
    """Problems of the STEP file at ``path`` (re-read by OCC in mm), against ``source`` (the OCC shape
    the model was read from, in the model's unit of ``unit_mm`` mm, or None) and its face count."""
    reader = STEPControl_Reader()
    if reader.ReadFile(str(path)) != IFSelect_ReturnStatus.IFSelect_RetDone:
        return ["OpenCASCADE cannot read the written file back"]
    reader.TransferRoots()
    shape = reader.OneShape()
    faces = _faces(shape)
    problems = [f"OpenCASCADE calls it invalid: {p}" for p in _invalid_faces(shape, faces)]
    if len(faces) != n_faces:
        problems.append(f"it has {len(faces)} faces, the model {n_faces}")
        return problems
    if source is None:
        return problems
    before = _faces(source)
    if len(before) == len(faces):
        for i, (old, new) in enumerate(zip(before, faces)):
            a0, a1 = _area(old) * unit_mm**2, _area(new)
            if a0 > 0 and not a0 / AREA_FACTOR <= a1 <= a0 * AREA_FACTOR:
                problems.append(f"face {i}'s area went from {a0:.4g} to {a1:.4g} (more than a factor "
                                f"{AREA_FACTOR:g}, AREA_FACTOR)")
    v0, v1 = _volume(source) * unit_mm**3, _volume(shape)
    if v0 > 0 and not v0 / VOLUME_FACTOR <= v1 <= v0 * VOLUME_FACTOR:
        problems.append(f"its volume went from {v0:.4g} to {v1:.4g} (more than a factor {VOLUME_FACTOR:g}, "
                        "VOLUME_FACTOR)")
    return problems
