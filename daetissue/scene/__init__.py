"""Layer 2, scene input: reading and validating scene files (``reading``), geometries
(``geometry``, ``points``, ``synthetic``), protocols (``protocol``) and the check that
the tissue is held (``mechanism``)."""

from .reading import Boundary, Scene, load_scene, scene_from_dict

__all__ = ["Boundary", "Scene", "load_scene", "scene_from_dict"]
