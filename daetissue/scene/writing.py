"""A scene written back as TOML: the scene as run, fully resolved (``RUN/scene.toml``).

Files the scene names (cell centres, label images, traces, per-bar parameters, a
prestressed start) are written as absolute paths, and the ``[solver]`` table holds the
options the run actually used, so that ``daetissue run RUN/scene.toml`` repeats the run
from anywhere.
"""

import copy
import math
from pathlib import Path

# dotted keys whose values are file names, relative to the scene file's folder
FILE_KEYS = ("geometry.file", "initial", "protocol.strain_file", "protocol.force_file",
             "law.bar_parameters")


def resolved(scene, solver=None):
    """The scene's dictionary with absolute file names and ``solver`` (a dict of the
    options used) as its ``[solver]`` table."""
    data = copy.deepcopy(scene.raw)
    data.setdefault("name", scene.name)
    for dotted in FILE_KEYS:
        *parents, last = dotted.split(".")
        table = data
        for key in parents:
            table = table.get(key, {}) if isinstance(table, dict) else {}
        if isinstance(table, dict) and isinstance(table.get(last), str):
            path = Path(table[last])
            if not path.is_absolute():
                table[last] = str((Path(scene.folder) / path).resolve())
    if solver is not None:
        data["solver"] = {k: v for k, v in solver.items() if v is not None}
    return data


def toml_text(data):
    """TOML text of a scene dictionary (tables, inline tables, arrays of tables)."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for section, table in data.items():
        if not isinstance(table, dict):
            continue
        plain = {k: v for k, v in table.items() if not _table_array(v)}
        arrays = {k: v for k, v in table.items() if _table_array(v)}
        lines.append(f"\n[{section}]")
        lines += [f"{k} = {_value(v)}" for k, v in plain.items()]
        for key, entries in arrays.items():
            for entry in entries:
                lines.append(f"\n[[{section}.{key}]]")
                lines += [f"{k} = {_value(v)}" for k, v in entry.items()]
    return "\n".join(lines) + "\n"


def _table_array(v):
    return isinstance(v, list) and v and all(isinstance(e, dict) for e in v)


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    return repr(v)
