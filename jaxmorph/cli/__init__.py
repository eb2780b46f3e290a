"""The ``jaxmorph`` command line (``jaxmorph info``, ...)."""

from ._main import build_parser as build_parser
from ._main import describe as describe
from ._main import main as main

__all__ = ["build_parser", "describe", "main"]
