"""Shared scene builders for the tests: plain dictionaries in the TOML layout."""

import copy
import json
import re

import pytest

POROUS_BAR = {"type": "porous", "k": 1.13, "gamma0": 1.119, "c1": 2.02, "c2_plus": 0.012,
              "c2_minus": 0.0012, "c3": 4.75, "P0": 1.0}
POROUS_TISSUE = {"type": "porous", "k": 0.97, "gamma0": 1.17, "c1": 2.13, "c2_plus": 0.012,
                 "c2_minus": 0.0012, "c3": 4.0, "P0": 1.0}
FIG_4_7 = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 1004.0,
           "oscillation": {"amplitude": 0.001, "frequency": 0.75, "start": 4.0,
                           "end": 1004.0}}


def bar_scene(law, protocol, output=None, solver=None, length=1.0):
    data = {"geometry": {"type": "bar", "length": length}, "law": copy.deepcopy(law),
            "protocol": copy.deepcopy(protocol)}
    if output:
        data["output"] = output
    if solver:
        data["solver"] = solver
    return data


def grid_scene(law, protocol, nx=4, ny=4, output=None, diagonals="one"):
    data = {"geometry": {"type": "grid", "nx": nx, "ny": ny, "spacing": 1.0,
                         "diagonals": diagonals},
            "law": copy.deepcopy(law),
            "boundary": {"fixed": "bottom", "driven": "top", "direction": "y"},
            "protocol": copy.deepcopy(protocol)}
    if output:
        data["output"] = output
    return data


def toml_text(data):
    """A minimal TOML writer for the scene dictionaries used in the tests (any string,
    key, nan and inf included: the fuzzed scenes of test_fuzz.py go through it)."""
    def string(v):
        # JSON's string escapes are TOML's, but for characters outside the BMP
        # (surrogate pairs) and DEL, which TOML wants raw and escaped respectively
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")

    def key(k):
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else string(k)

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return string(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{key(k)} = {value(x)}" for k, x in v.items()) + " }"
        return repr(v)
    lines = [f"{key(k)} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for section, table in data.items():
        if isinstance(table, dict):
            lines.append(f"\n[{key(section)}]")
            lines += [f"{key(k)} = {value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


@pytest.fixture
def write_scene(tmp_path):
    def write(data, name="scene.toml"):
        path = tmp_path / name
        path.write_text(toml_text(data) if isinstance(data, dict) else data)
        return path
    return write
