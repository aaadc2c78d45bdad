"""Layer 2, scene input: reading and validating scene files (``reading``), geometries
(``geometry``, ``points``, ``synthetic``, ``labels``), protocols (``protocol``,
``traces``), units, regions, and the check that the tissue is held (``mechanism``).

The names below are imported on first use (PEP 562), so that the command line starts
without loading the scene reader's dependencies.
"""

import importlib

__all__ = ["Boundary", "Scene", "load_scene", "scene_from_dict"]


def __getattr__(name):
    if name in __all__:
        return getattr(importlib.import_module(".reading", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
