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

The public names are imported on first use (PEP 562): ``import daetissue`` costs only
the error classes, so that ``daetissue --help`` does not load CasADi, scikit-sundae,
SciPy or Matplotlib (docs/performance.md, "Start-up").
"""

import importlib

from .errors import DaetissueError, SceneError, SolverError

__version__ = "0.1.0"
__all__ = ["load_scene", "scene_from_dict", "simulate", "sweep", "Scene", "Result",
           "DaetissueError", "SceneError", "SolverError"]

# public name -> the module that defines it, imported when the name is first read
_LAZY = {"load_scene": ".scene", "scene_from_dict": ".scene", "Scene": ".scene",
         "simulate": ".api", "Result": ".results.result", "sweep": ".apps.sweep"}
# subpackages that ``import daetissue`` used to load eagerly: still reachable as
# attributes (daetissue.scene.Scene) without an explicit import
_SUBMODULES = {"api", "analysis", "apps", "dae", "model", "options", "results", "scene",
               "solvers"}


def __getattr__(name):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value             # later reads skip __getattr__
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__) | _SUBMODULES)
