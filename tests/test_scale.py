"""Issue 18: a cheap start-up, and the positions-only factorisation's two paths."""

import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("casadi", "sksundae", "matplotlib", "scipy.sparse")


def _modules_after(code):
    """The heavy modules present in sys.modules after running ``code`` in a fresh
    interpreter on this tree."""
    probe = code + f"\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          env=env, cwd=ROOT, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_cli_import_loads_no_heavy_module():
    assert _modules_after("import daetissue.apps.cli") == []


def test_package_import_is_lazy_and_names_resolve_on_use():
    assert _modules_after("import daetissue") == []
    # reading a public name imports its module: simulate brings CasADi and IDA in
    loaded = _modules_after("import daetissue\nf = daetissue.simulate\n"
                            "assert f.__module__ == 'daetissue.api', f.__module__")
    assert "casadi" in loaded and "sksundae" in loaded


def test_lazy_names_and_unknown_attribute():
    import daetissue
    from daetissue.scene import Scene, load_scene
    assert daetissue.load_scene is load_scene and daetissue.Scene is Scene
    assert {"simulate", "Result", "scene"} <= set(dir(daetissue))
    with pytest.raises(AttributeError, match="has no attribute 'simulat'"):
        daetissue.simulat
