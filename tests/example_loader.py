"""Import an example script (``examples/<case>/<script>.py``) as a module, for tests."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(path):
    """The module of ``path`` (absolute, or relative to ``examples/``), named after its file."""
    path = Path(path)
    if not path.is_absolute():
        path = EXAMPLES / path
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
