"""What the grid package raises and warns: failed projections, stale caches."""

from __future__ import annotations

import numpy as np

__all__ = ["ProjectionError", "ProjectionWarning", "StaleCacheError"]


class ProjectionError(ValueError):
    """Nodes that could not be projected within tolerance; ``nodes`` lists them."""

    def __init__(self, message: str, nodes: np.ndarray):
        super().__init__(message)
        self.nodes = nodes


class ProjectionWarning(UserWarning):
    """Nodes accepted although off the B-Rep by more than their tolerance (or, with
    ``on_error="warn"``, by more than 10 times it)."""


class StaleCacheError(ValueError):
    """A projection cache written for another model, other nodes or other settings.

    A ValueError (as before it had its own class), so ``except ValueError`` still
    catches it; ``path`` is the cache file and ``problems`` says what differs.
    """

    def __init__(self, message: str, path, problems: list[str]):
        super().__init__(message)
        self.path = path
        self.problems = list(problems)
