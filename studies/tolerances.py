"""How close each tolerance of the closed-form tests is to the accuracy it checks.

Every ``assert error < bound`` and ``assert value == pytest.approx(exact, rel=r)`` (or
``abs=``) of the chosen test files is rewritten (in a copy of the tests, by the ast)
to record the measured left side and the bound, and still to fail as before; the tests
then run, and the table lists each assertion with measured, bound and bound/measured.
A ratio above 10 is a tolerance looser than 10x the measured accuracy (issue 19.4).

    python studies/tolerances.py [files ...]   (default: the closed-form test files)
"""

import ast
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile

ROOT = Path(__file__).resolve().parents[1]
FILES = ("tests/test_closed_forms.py", "tests/test_rheology.py", "tests/test_theta.py",
         "tests/test_rheometry.py", "tests/test_grids.py", "tests/test_prestress.py")

PROBE = '''import json, os
RECORDS = []

def _measure(where, text, left, right):
    left, right = float(left), float(right)
    RECORDS.append((where, text, abs(left), abs(right)))
    assert left < right, f"{text}: {left!r} >= {right!r}"

def _measure_approx(where, text, value, approx):
    try:
        exact = float(approx.expected)
    except (TypeError, ValueError):          # approx of a sequence: not recorded
        assert value == approx, text
        return
    error = abs(float(value) - exact)
    rel, tol_abs = approx.rel, approx.abs
    if rel is not None and exact != 0:
        RECORDS.append((where, text, error / abs(exact), rel))
    elif tol_abs is not None:
        RECORDS.append((where, text, error, tol_abs))
    assert value == approx, text

def dump():
    with open(os.environ["TOLERANCE_RECORDS"], "a") as fh:
        for r in RECORDS:
            fh.write(json.dumps(r) + "\\n")
'''
CONFTEST_HOOK = '''

def pytest_sessionfinish(session, exitstatus):
    import _tolerance_probe
    _tolerance_probe.dump()
'''


class Rewriter(ast.NodeTransformer):
    def __init__(self, name):
        self.name = name

    def visit_Assert(self, node):
        t = node.test
        if not (isinstance(t, ast.Compare) and len(t.ops) == 1):
            return node
        where = ast.Constant(f"{self.name}:{node.lineno}")
        text = ast.Constant(ast.unparse(t))
        right = t.comparators[0]
        if isinstance(t.ops[0], (ast.Lt, ast.LtE)):
            call = ast.Call(ast.Name("_measure", ast.Load()), [where, text, t.left, right], [])
        elif (isinstance(t.ops[0], ast.Eq) and isinstance(right, ast.Call)
              and ast.unparse(right.func) == "pytest.approx"):
            call = ast.Call(ast.Name("_measure_approx", ast.Load()),
                            [where, text, t.left, right], [])
        else:
            return node
        return ast.copy_location(ast.Expr(call), node)


def main(argv=None):
    files = (argv if argv else sys.argv[1:]) or list(FILES)
    with tempfile.TemporaryDirectory() as tmp:
        tests = Path(tmp, "tests")
        shutil.copytree(ROOT / "tests", tests,
                        ignore=shutil.ignore_patterns("__pycache__", ".pytest_cache"))
        shutil.copytree(ROOT / "models", Path(tmp, "models"))
        (tests / "_tolerance_probe.py").write_text(PROBE)
        with open(tests / "conftest.py", "a") as fh:
            fh.write(CONFTEST_HOOK)
        for name in files:
            path = Path(tmp, name)
            tree = Rewriter(Path(name).name).visit(ast.parse(path.read_text()))
            tree.body.insert(0, ast.parse("from _tolerance_probe import _measure, "
                                          "_measure_approx").body[0])
            path.write_text(ast.unparse(ast.fix_missing_locations(tree)))
        records = Path(tmp, "records.jsonl")
        env = dict(os.environ, TOLERANCE_RECORDS=str(records),
                   PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        *files], cwd=tmp, env=env)
        rows = [json.loads(line) for line in records.read_text().splitlines()]
    # the loosest occurrence of each assertion (parametrised tests run it several times)
    worst = {}
    for where, text, measured, bound in rows:
        ratio = bound / measured if measured > 0 else float("inf")
        if where not in worst or ratio < worst[where][3]:
            worst[where] = (text, measured, bound, ratio)
    print("| assertion | measured | bound | bound/measured |\n|---|---|---|---|")
    for where, (text, measured, bound, ratio) in worst.items():
        flag = " **loose**" if ratio > 10 else ""
        print(f"| {where} `{text[:70]}` | {measured:.2e} | {bound:.2e} | {ratio:.3g}{flag} |")


if __name__ == "__main__":
    main()
