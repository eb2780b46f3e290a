"""The ``jaxmorph`` command line (``jaxmorph info``, ``demo``, ``morph``, ``project``, ``gradient``,
``check``) and its TOML case files (format: ``CASE_FORMAT.md`` in this folder)."""

from ._case import CaseError as CaseError
from ._case import load_case as load_case
from ._main import build_parser as build_parser
from ._main import describe as describe
from ._main import main as main

__all__ = ["CaseError", "build_parser", "describe", "load_case", "main"]
