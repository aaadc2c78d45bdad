"""The package's layers (issue 12): no module imports a higher layer, and no import cycle.

Every module under ``daetissue/`` is read with ``ast`` (never imported): module-level and
function-local imports, absolute and relative, are resolved to the package's own modules
and each module is mapped to its layer,

    0 errors, options | 1 model | 2 scene | 3 dae | 4 solvers | 5 results |
    6 analysis | 7 api | 8 apps | top: daetissue/__init__.py, __main__.py.

A module may import its own layer or any layer below.  The implicit import of a parent
package (``import daetissue.dae.system`` runs ``daetissue/__init__.py`` first) is not an
edge: counting it would make every module depend on the top.  Imports under
``if TYPE_CHECKING:`` count too: a type-only upward import is still an upward dependency.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "daetissue"

# dotted prefix -> (rank, name); the longest matching prefix wins
LAYERS = {
    "daetissue.errors": (0, "base"), "daetissue.options": (0, "base"),
    "daetissue.model": (1, "model"), "daetissue.scene": (2, "scene"),
    "daetissue.dae": (3, "dae"), "daetissue.solvers": (4, "solvers"),
    "daetissue.results": (5, "results"), "daetissue.analysis": (6, "analysis"),
    "daetissue.api": (7, "api"), "daetissue.apps": (8, "apps"),
    "daetissue": (9, "top"), "daetissue.__main__": (9, "top"),
}


def layer_of(module, layers=LAYERS):
    """(rank, name) of a dotted module name, or None when no layer claims it.

    ``daetissue`` itself claims only ``daetissue`` (the package's ``__init__``), not its
    submodules: a new top-level module must be placed in ``LAYERS`` explicitly."""
    best = None
    for prefix, layer in layers.items():
        exact_only = prefix.count(".") == 0 or prefix.endswith("__main__")
        if module == prefix or (not exact_only and module.startswith(prefix + ".")):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, layer)
    return best[1] if best else None


def module_files(package=PACKAGE):
    """{dotted name: (path, is_package)} for every .py file of the package."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(package.parent).with_suffix("").parts
        is_package = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return out


def imports_of(source, module, is_package, known):
    """[(imported module, line)] of the package's own modules imported anywhere in source.

    ``from X import a`` imports ``X.a`` when that is a module of the package, else ``X``;
    relative imports are resolved against ``module`` (its own name if it is a package)."""
    base = module.split(".") if is_package else module.split(".")[:-1]
    found = []

    def own(name):
        while name and name not in known:       # daetissue.dae.system.System -> ...system
            name = name.rpartition(".")[0]
        return name

    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[:len(base) - node.level + 1]
                origin = ".".join(stem + ([node.module] if node.module else []))
            else:
                origin = node.module or ""
            targets = [f"{origin}.{a.name}" if f"{origin}.{a.name}" in known else origin
                       for a in node.names]
        else:
            continue
        for target in targets:
            target = own(target)
            if target and target != module and (target, node.lineno) not in found:
                found.append((target, node.lineno))
    return found


def import_graph(package=PACKAGE):
    """{module: [(imported module, line)]} over the whole package."""
    files = module_files(package)
    return {name: imports_of(path.read_text(), name, is_package, files)
            for name, (path, is_package) in files.items()}


def unplaced(graph, layers=LAYERS):
    """Modules no layer claims."""
    return [m for m in graph if layer_of(m, layers) is None]


def upward_imports(graph, layers=LAYERS):
    """One line per import of a higher layer: importer, imported module, their layers."""
    out = []
    for importer, targets in sorted(graph.items()):
        low = layer_of(importer, layers)
        for target, line in targets:
            high = layer_of(target, layers)
            if low and high and high[0] > low[0]:
                out.append(f"{importer} (layer {low[0]} {low[1]}) imports {target} "
                           f"(layer {high[0]} {high[1]}) at line {line}")
    return out


def cycles(graph):
    """Each import cycle once, as 'a -> b -> ... -> a' (Tarjan's strongly connected
    components; one shortest cycle through the first module of each component)."""
    edges = {m: sorted({t for t, _ in ts if t in graph}) for m, ts in graph.items()}
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):                       # recursion depth <= number of modules (~50)
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            comps.append(comp)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    out = []
    for comp in comps:
        if len(comp) < 2:
            continue
        start = min(comp)
        paths, seen = [[start]], {start}
        while paths:                    # breadth first inside the component, back to start
            path = paths.pop(0)
            nxt = [w for w in edges[path[-1]] if w in comp]
            if start in nxt:
                out.append(" -> ".join(path + [start]))
                break
            for w in nxt:
                if w not in seen:
                    seen.add(w)
                    paths.append(path + [w])
    return sorted(out)


GRAPH = import_graph()


def test_every_module_has_a_layer():
    missing = unplaced(GRAPH)
    assert not missing, "modules not assigned to a layer (add them to LAYERS): " + \
        ", ".join(missing)


def test_no_import_goes_up_a_layer():
    bad = upward_imports(GRAPH)
    assert not bad, "imports of a higher layer:\n" + "\n".join(bad)


def test_no_import_cycle():
    found = cycles(GRAPH)
    assert not found, "import cycles:\n" + "\n".join(found)


def test_the_graph_sees_the_package():
    # the checker reads real imports: simulate's module-level ones (the package top
    # imports its names lazily, by importlib, on first use), and a function-local one
    assert {"daetissue.solvers.ida", "daetissue.dae.system", "daetissue.errors"} <= \
        {t for t, _ in GRAPH["daetissue.api"]}
    assert "daetissue.results.dataset" in {t for t, _ in GRAPH["daetissue.results.result"]}


def test_parser_resolves_relative_absolute_and_local_imports():
    known = {"pkg", "pkg.a", "pkg.a.x", "pkg.a.y", "pkg.b", "pkg.b.z"}
    source = ("import numpy\n"
              "from . import y\n"                       # sibling module
              "from .y import thing\n"                  # name from a sibling module
              "from ..b import z, something\n"          # a module and a name of pkg.b
              "import pkg.b.z.deep\n"                   # resolves to the deepest own module
              "def f():\n"
              "    from pkg import a\n")                # function-local, absolute
    assert imports_of(source, "pkg.a.x", False, known) == [
        ("pkg.a.y", 2), ("pkg.a.y", 3), ("pkg.b.z", 4), ("pkg.b", 4), ("pkg.b.z", 5),
        ("pkg.a", 7)]
    # inside a package's __init__, "." is the package itself
    assert imports_of("from .x import q\n", "pkg.a", True, known) == [("pkg.a.x", 1)]


def test_checker_reports_a_fake_upward_import_and_cycle():
    layers = {"fake.low": (0, "low"), "fake.high": (1, "high")}
    graph = {"fake.low.a": [("fake.high.b", 3)],            # upward
             "fake.high.b": [("fake.high.c", 1)],
             "fake.high.c": [("fake.high.b", 7)],           # cycle b -> c -> b
             "fake.low.d": [("fake.low.a", 2)],             # same layer: allowed
             "fake.loose": []}
    assert upward_imports(graph, layers) == [
        "fake.low.a (layer 0 low) imports fake.high.b (layer 1 high) at line 3"]
    assert cycles(graph) == ["fake.high.b -> fake.high.c -> fake.high.b"]
    assert unplaced(graph, layers) == ["fake.loose"]
    # a new top-level module of the real package belongs to no layer until placed
    assert layer_of("daetissue.newtool") is None and layer_of("daetissue") == (9, "top")
    assert layer_of("daetissue.dae.layout") == (3, "dae")
    graph["fake.high.c"] = [("fake.low.d", 1)]               # a longer cycle across layers:
    assert cycles(graph) == [                                # c -> d -> a -> b -> c
        "fake.high.b -> fake.high.c -> fake.low.d -> fake.low.a -> fake.high.b"]
