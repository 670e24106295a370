"""The package's error for invalid input, importable by every module without importing the scene schema."""
from __future__ import annotations

__all__ = ["SceneError"]


class SceneError(ValueError):
    """Invalid scene input (one line: key and what is allowed)."""
