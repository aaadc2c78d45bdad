"""daetissue: tissue rheology as one index-1 DAE.

Cell centres joined by bars whose resting lengths and porosities evolve (the models of
Asadipour's thesis, "Rheological models for tissue relaxation and fluidisation"):
algebraic force balance for the free node positions and ODEs for every bar's internal
states, integrated by SUNDIALS IDA with CasADi Jacobians and cross-checked against the
thesis's fixed-step theta-scheme.

    import daetissue
    scene = daetissue.load_scene("models/fluidisation_single_bar.toml")
    result = daetissue.simulate(scene, method="ida", rtol=1e-8)
    result.t, result.strain, result.force, result.states["P"]
"""

from .errors import DaetissueError, SceneError, SolverError
from .results.recorder import Result
from .scene import Scene, load_scene, scene_from_dict
from .api import simulate
from .apps.sweep import sweep

__version__ = "0.1.0"
__all__ = ["load_scene", "scene_from_dict", "simulate", "sweep", "Scene", "Result",
           "DaetissueError", "SceneError", "SolverError"]
