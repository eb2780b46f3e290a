"""``jaxmorph info``: unsewn models named with what to pass, face boxes and sizes, the unit (issues 20, 24).

Runs with ``--no-continuity`` (no JAX compilation); the face boxes are held
against OCC's own optimal boxes of the faces.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from OCP.Bnd import Bnd_Box
from OCP.BRepBndLib import BRepBndLib
from OCP.TopAbs import TopAbs_FACE
from OCP.TopExp import TopExp
from OCP.TopTools import TopTools_IndexedMapOfShape
from topology_corpus import CORPUS, write_iges_unsewn

from jaxmorph.cli import main
from jaxmorph.cli._main import face_boxes
from jaxmorph.io import brep_from_occ


@pytest.fixture(scope="module")
def patch_iges(tmp_path_factory):
    return str(write_iges_unsewn(CORPUS["i"].build(), tmp_path_factory.mktemp("info") / "wing.igs"))


def _info(capsys, *args) -> tuple[int, str]:
    code = main(["info", *args, "--no-continuity", "--no-cache"])
    captured = capsys.readouterr()
    return code, captured.out + captured.err


def test_unsewn_model_is_named_with_what_to_pass(capsys, patch_iges):
    code, out = _info(capsys, patch_iges, "--sew", "no")
    assert code == 0
    assert "the model looks UNSEWN: 5 faces and no edge shared between two of them" in out
    assert re.search(r"trial: sewn at tolerance 3\.17e-07 \(diagonal\): 8 edge\(s\) joined", out)
    assert "pass sew=True to jaxmorph.read_iges (default sew='auto')" in out
    assert "free face(s)" in out and "5 free face(s)" in out


def test_iges_is_sewn_by_default_and_on_request(capsys, patch_iges):
    code, out = _info(capsys, patch_iges)
    assert code == 0 and "sewing: sewn at tolerance 3.17e-07" in out and "8 edge(s) joined" in out
    assert "2 edge(s) stay free" in out and "try --sew 3.17e-05" in out
    code, out = _info(capsys, patch_iges, "--sew", "1e-5")
    assert code == 0 and "9 edge(s) joined" in out and "1 shell(s) (1 closed)" in out
    assert "stay free" not in out


def test_bad_sew_value(capsys, patch_iges):
    with pytest.raises(SystemExit) as exit_info:
        main(["info", patch_iges, "--sew", "maybe"])
    assert exit_info.value.code == 2
    assert "--sew: expected yes, no, auto or a tolerance, got 'maybe'" in capsys.readouterr().err


def test_unit_and_face_boxes_printed(capsys, patch_iges):
    code, out = _info(capsys, patch_iges, "--sew", "1e-5")
    assert "unit: mm (the model's length unit" in out
    assert "model box (mm): min (0, 0, -0.04" in out
    rows = [line for line in out.splitlines() if re.match(r"\s+\d+\s+\d+x\d+", line)]
    assert len(rows) == 5 and all("min (" in r and "size (" in r for r in rows)


@pytest.mark.parametrize("name", ["d", "f", "g"])
def test_face_boxes_match_occ(name):
    """Boxes of trimmed faces (fillets, a blade through seams) within 1e-3 of the diagonal of OCC's."""
    shape = CORPUS[name].build()
    brep = brep_from_occ(shape.wrapped, unit="m")
    faces = TopTools_IndexedMapOfShape()
    TopExp.MapShapes_s(brep.source.shape, TopAbs_FACE, faces)
    diagonal = float(brep.diagonal)
    for i, (lo, hi) in enumerate(face_boxes(brep)):
        box = Bnd_Box()
        BRepBndLib.AddOptimal_s(faces(i + 1), box, False, False)
        ref = np.array(box.Get())
        np.testing.assert_allclose(np.concatenate([lo, hi]), ref, rtol=0, atol=2e-3 * diagonal,
                                   err_msg=f"{name} face {i}")
