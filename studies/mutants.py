"""Deliberate errors in the laws and kernels, and which test catches each (issue 19.5).

Each mutant is a textual patch of ``daetissue/model/laws.py`` or
``daetissue/model/kernels.py``: pairs (anchor, replacement), each anchor found exactly
once, or the script stops and says which anchor is missing.  The patch is applied to a
copy of the package and its tests in a temporary directory -- never in place -- and
the fast test suite runs there with ``-x`` (``PYTHONPATH`` and the working directory
point at the copy, which the process that runs pytest checks; ``DAETISSUE_CACHE`` is a
temporary directory, so the compiled kernels of mutants never reach the real cache).
Before the mutants, the unpatched copy must pass the same suite, or a "caught" would
mean nothing.

    python studies/mutants.py                  # every mutant, the table on stdout
    python studies/mutants.py --only c2_swapped p_dropped_from_L
    python studies/mutants.py --tests tests/test_closed_forms.py --no-baseline

Exit status 1 if a mutant survives (or the baseline fails), 2 if an anchor is missing.
"""

import argparse
from dataclasses import dataclass
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]
LAWS, KERNELS = "daetissue/model/laws.py", "daetissue/model/kernels.py"

# cheap closed forms first, so that -x stops early; the theta-IDA porous grid (17 s) is
# left out: the reference solver covers the porous grid.
FAST_TESTS = ("tests/test_closed_forms.py", "tests/test_rheology.py",
              "tests/test_reference_solver.py", "tests/test_jacobian.py",
              "tests/test_theta.py")
CHECK_AND_RUN = """import sys, daetissue, pytest
if not daetissue.__file__.startswith(sys.argv[1]):
    sys.exit('mutants: the package imported is not the copy: ' + daetissue.__file__)
sys.exit(pytest.main(sys.argv[2:]))"""
DESELECT = ("tests/test_theta.py::test_theta_and_ida_answer_for_each_other_on_the_porous_grid",)


@dataclass(frozen=True)
class Mutant:
    name: str
    what: str
    file: str
    patches: tuple          # (anchor, replacement) pairs


MUTANTS = (
    Mutant("c3_inverted", "porosity switch s = P0 - P (L/L0)^c3 instead of (L0/L)^c3",
           LAWS, (('P * (L0 / L) ** p["c3"]', 'P * (L / L0) ** p["c3"]'),)),
    Mutant("c2_swapped", "c2_plus and c2_minus swapped (by sign and by mode)", LAWS,
           (('ca.if_else(s > 0, p["c2_plus"], p["c2_minus"])',
             'ca.if_else(s > 0, p["c2_minus"], p["c2_plus"])'),
            ('ca.if_else(mode[0] > 0, p["c2_plus"],\n'
             '                        ca.if_else(mode[0] < 0, p["c2_minus"]',
             'ca.if_else(mode[0] > 0, p["c2_minus"],\n'
             '                        ca.if_else(mode[0] < 0, p["c2_plus"]'))),
    Mutant("damage_sign", "stiffness factor 1 + c1 (P - P0)/P0 instead of 1 - ...", LAWS,
           (('stiffness_factor = 1 - p["c1"]', 'stiffness_factor = 1 + p["c1"]'),)),
    Mutant("p_dropped_from_L", "Ldot = gamma0 (l - L): the porosity P dropped (4.13)",
           LAWS, (('zd[0] - p["gamma0"] * P * (l - L)', 'zd[0] - p["gamma0"] * (l - L)'),)),
    Mutant("maxwell_alpha_sign", "exponential elasticity k0 ee exp(+alpha ee^2) (3.19)",
           LAWS, (('ca.exp(-p["alpha"] * ee**2)', 'ca.exp(p["alpha"] * ee**2)'),)),
    Mutant("maxwell_beta_sign", "exponential viscosity eta0 exp(+beta ev^2) (3.23)",
           LAWS, (('ca.exp(-p["beta"] * ev**2)', 'ca.exp(p["beta"] * ev**2)'),)),
    Mutant("gamma_factor", "active rate 2 gamma L (ee - ec): a factor 2 in gamma", LAWS,
           (('rate = p["gamma"] * L * (ee - p["ec"])',
             'rate = 2 * p["gamma"] * L * (ee - p["ec"])'),)),
    Mutant("gamma_without_L", "active rate gamma (ee - ec): the factor L dropped (5.8)",
           LAWS, (('rate = p["gamma"] * L * (ee - p["ec"])',
                   'rate = p["gamma"] * (ee - p["ec"])'),)),
    Mutant("active_strain_on_L0", "active elastic strain (l - L)/L0 instead of /L", LAWS,
           (('        L = z[0]\n        ee = (l - L) / L\n',
             '        L = z[0]\n        ee = (l - L) / L0\n'),)),
    Mutant("elastic_strain_unscaled", "elastic strain l - L0, not divided by L0", LAWS,
           (('strain = (l - L0) / L0', 'strain = (l - L0)'),)),
    Mutant("maxwell_eta_multiplies", "Maxwell rate evdot = eta N instead of N / eta", LAWS,
           (('rate_residual=viscosity * zd[0] - N', 'rate_residual=zd[0] - viscosity * N'),)),
    Mutant("spring_on_l", "generalized spring k_spring (l - L0)/l instead of /L0", LAWS,
           (('N = p["k_spring"] * (l - L0) / L0', 'N = p["k_spring"] * (l - L0) / l'),)),
    Mutant("c2_mode_inverted", "a forced mode -1 gives c2_plus (exact switching only)",
           LAWS, (('ca.if_else(mode[0] > 0, p["c2_plus"]',
                   'ca.if_else(mode[0] < 0, p["c2_plus"]'),
                  ('ca.if_else(mode[0] < 0, p["c2_minus"]',
                   'ca.if_else(mode[0] > 0, p["c2_minus"]'))),
    Mutant("rz_transposed", "bar_functions: Rz = dr/dz + cj dr/dzd transposed", KERNELS,
           (('Rz = ca.jacobian(r, z) + cj * ca.jacobian(r, zd)\n    stacked',
             'Rz = (ca.jacobian(r, z) + cj * ca.jacobian(r, zd)).T\n    stacked'),)),
    Mutant("k_sign", "bar_functions: K = -dg/dxj (the tangent stiffness block negated)",
           KERNELS, (('K = ca.jacobian(g, xj)\n    Gz = ca.jacobian(g, z)\n    Rx',
                      'K = -ca.jacobian(g, xj)\n    Gz = ca.jacobian(g, z)\n    Rx'),)),
    Mutant("force_direction", "bar_functions: g = N e at the i end instead of the j end",
           KERNELS, (('    g = N * e\n\n    args', '    g = -N * e\n\n    args'),)),
)


def fail(message):
    """Stop loudly: a mutant that cannot be applied must never pass as caught."""
    print(f"mutants: {message}", file=sys.stderr)
    sys.exit(2)


def patch(text, mutant):
    """``text`` with every (anchor, replacement) of ``mutant`` applied, each anchor
    required exactly once."""
    for anchor, replacement in mutant.patches:
        n = text.count(anchor)
        if n != 1:
            fail(f"{mutant.name}: anchor {anchor!r} found {n} times in "
                     f"{mutant.file} (expected once): update the mutant")
        text = text.replace(anchor, replacement)
    return text


def copy_tree(dest):
    """The package, tests and scene files copied to ``dest`` (no caches, no runs)."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache", "*.so")
    for name in ("daetissue", "tests", "models"):
        shutil.copytree(ROOT / name, dest / name, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")


def run_suite(mutant, tests, deselect, timeout):
    """Run ``tests`` on a patched copy; returns (caught, by which test, seconds)."""
    with tempfile.TemporaryDirectory(prefix="daetissue-mutant-") as tmp:
        tree = Path(tmp, "tree")
        copy_tree(tree)
        if mutant is not None:
            path = tree / mutant.file
            path.write_text(patch(path.read_text(), mutant))
        env = dict(os.environ, PYTHONPATH=str(tree), DAETISSUE_CACHE=str(Path(tmp, "cache")),
                   PYTHONDONTWRITEBYTECODE="1")
        # one process: check that the copy is the package imported, then run pytest
        cmd = [sys.executable, "-c", CHECK_AND_RUN, str(tree), "-x", "-q", "-p",
               "no:cacheprovider", "-rfE", *tests, *(f"--deselect={d}" for d in deselect)]
        start = time.perf_counter()
        try:
            out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True,
                                 timeout=timeout)
        except subprocess.TimeoutExpired:
            return True, f"(timeout after {timeout:.0f} s)", time.perf_counter() - start
        seconds = time.perf_counter() - start
        if out.returncode == 0:
            return False, "", seconds
        # "FAILED tests/x.py::name[param id] - message"
        failed = re.findall(r"^(?:FAILED|ERROR) (.+?)(?: - .*)?$", out.stdout, re.M)
        if not failed:                      # not a test failure: collection, usage, crash
            fail(f"pytest exited {out.returncode} without a failed test:\n"
                 + (out.stdout + out.stderr)[-2000:])
        return True, failed[0], seconds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--only", nargs="+", metavar="NAME", help="run these mutants")
    parser.add_argument("--tests", nargs="+", default=list(FAST_TESTS))
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the run of the unpatched copy")
    parser.add_argument("--timeout", type=float, default=600.0, help="per run, seconds")
    parser.add_argument("--list", action="store_true", help="list the mutants and stop")
    args = parser.parse_args(argv)
    known = {m.name: m for m in MUTANTS}
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:24s} {m.file:28s} {m.what}")
        return 0
    unknown = [n for n in args.only or () if n not in known]
    if unknown:
        parser.error(f"unknown mutant {', '.join(unknown)} (see --list)")
    chosen = [known[n] for n in args.only] if args.only else list(MUTANTS)
    for m in chosen:                                    # every anchor, before any run
        patch((ROOT / m.file).read_text(), m)
    deselect = [d for d in DESELECT if d.split("::")[0] in args.tests]
    if not args.no_baseline:
        failed, by, seconds = run_suite(None, args.tests, deselect, args.timeout)
        print(f"baseline (unpatched copy): {'FAILS ' + by if failed else 'passes'} "
              f"({seconds:.0f} s)", flush=True)
        if failed:
            return 1
    print(f"| mutant | file | caught | by | seconds |\n|---|---|---|---|---|", flush=True)
    survivors = []
    for m in chosen:
        caught, by, seconds = run_suite(m, args.tests, deselect, args.timeout)
        print(f"| {m.name}: {m.what} | {Path(m.file).name} | {'yes' if caught else 'NO'} "
              f"| {by or '-'} | {seconds:.0f} |", flush=True)
        if not caught:
            survivors.append(m.name)
    print(f"{len(chosen) - len(survivors)} of {len(chosen)} mutants caught"
          + (f"; survivors: {', '.join(survivors)}" if survivors else ""))
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
