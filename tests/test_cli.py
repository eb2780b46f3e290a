"""The jaxmorph command line: info and demo."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxmorph.cli import main

DATA = Path(__file__).parent / "data"


def test_info_on_real_files(capsys):
    # continuity on the wing's two seams (it runs op by op: the U-bend's 12 edges took 7 s more;
    # test_step checks continuity() on the U-bend itself)
    assert main(["info", str(DATA / "simple_wing.stp")]) == 0
    out = capsys.readouterr().out
    assert "unit: ft" in out
    assert "continuity over 2 shared edges: max G0 gap" in out
    assert main(["info", str(DATA / "ubend2.stp"), "--no-continuity"]) == 0
    out = capsys.readouterr().out
    assert "faces: 4   edges: 12   vertices: 8" in out
    assert "unit: mm" in out
    assert "8x3" in out  # degree 8 x 3 B-spline faces
    assert "max G0 gap" not in out


def test_info_errors_name_the_file(tmp_path, capsys):
    missing = tmp_path / "nope.step"
    assert main(["info", str(missing)]) == 2
    assert "nope.step" in capsys.readouterr().err
    text = tmp_path / "notes.step"
    text.write_text("this is not a STEP file\n")
    assert main(["info", str(text)]) == 2
    assert "notes.step" in capsys.readouterr().err


def test_demo_into_an_existing_file_is_a_clear_error(tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("x")
    assert main(["demo", "--out", str(target), "--quiet"]) == 2
    assert "taken" in capsys.readouterr().err
    assert target.read_text() == "x"


def test_no_command_prints_help(capsys):
    assert main([]) == 2
    assert "demo" in capsys.readouterr().out


@pytest.mark.slow
def test_demo_writes_a_valid_morphed_model(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["valid_after_reimport"] is True
    assert report["free_edges_after_reimport"] == 0
    assert report["morphed_counts_after_reimport"] == report["counts"]
    assert report["max_edge_tolerance_mm"]["morphed"] <= 1.01 * max(
        1e-7, report["max_edge_tolerance_mm"]["reference"])
    # the bent tip opens a gap at the planar tip cap; G0Repair closes it
    gaps = report["max_g0_gap_relative"]
    assert gaps["reference"] <= 1e-9
    assert gaps["morphed"] >= 1e-5
    assert gaps["repaired"] <= 1e-8
    assert report["g0_repair"]["refined"]
    # the shape really changed
    assert abs(report["volume_mm3"]["morphed"] / report["volume_mm3"]["reference"] - 1) > 1e-4
    assert (out / "before_after.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "morphed.step").stat().st_size > 1000
    assert not list(out.glob("*.tmp"))
    d = np.array(report["handle_displacements"][0])
    assert d.shape == (4, 3)


def test_console_script_is_installed():
    exe = shutil.which("jaxmorph")
    cmd = [exe] if exe else [sys.executable, "-m", "jaxmorph.cli"]
    out = subprocess.run(cmd + ["--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "info" in out.stdout and "demo" in out.stdout
