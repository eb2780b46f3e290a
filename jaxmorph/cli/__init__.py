"""The ``jaxmorph`` command line (``jaxmorph info``, ``demo``, ``morph``, ``project``, ``gradient``,
``check``) and its TOML case files (format: ``CASE_FORMAT.md`` in this folder).

What the sub-commands do is also callable from Python, for scripts such as
``examples/wing_body/wing_body_case.py``: `load_case` reads a case file,
`run_morph` / `run_project` / `run_gradient` / `run_check` run it (each returns the report the
command prints), `bundled_case` and `bundled_model` name the demo's files and `draw` makes the
demo's picture.
"""

from ._case import CaseError as CaseError
from ._case import load_case as load_case
from ._demo import bundled_case as bundled_case
from ._demo import bundled_model as bundled_model
from ._demo import draw as draw
from ._demo import run_demo as run_demo
from ._main import build_parser as build_parser
from ._main import describe as describe
from ._main import main as main
from ._run import run_check as run_check
from ._run import run_gradient as run_gradient
from ._run import run_morph as run_morph
from ._run import run_project as run_project

__all__ = ["CaseError", "build_parser", "bundled_case", "bundled_model", "describe", "draw", "load_case",
           "main", "run_check", "run_demo", "run_gradient", "run_morph", "run_project"]
