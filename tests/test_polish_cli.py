"""The command line's polish: --version, the bare usage, help with defaults, choices
from daetissue.options, one-line file-system and range errors (exit 2), options of the
other integrator refused, ``examples``, and the wheel that ships the scenes."""

import argparse
import os
import re
from pathlib import Path
import subprocess
import sys
import tomllib
import zipfile

import pytest

import daetissue
from daetissue import options
from daetissue.apps import cli
from daetissue.apps.cli import build_parser, main

from conftest import POROUS_BAR, bar_scene

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"strain": [[0.0, 0.0], [1.0, 0.1]], "end": 2.0}


def subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_version_is_single_sourced(capsys):
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out == f"daetissue {daetissue.__version__}\n"
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"]
    assert project["project"]["dynamic"] == ["version"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {
        "attr": "daetissue.__version__"}


def test_bare_daetissue_prints_the_usage_and_exits_2(capsys):
    assert main([]) == 2
    said = capsys.readouterr()
    assert said.out == ""
    assert said.err.startswith("usage: daetissue [-h] [--version] COMMAND")
    for name in subparsers():
        assert f"    {name}" in said.err


def test_every_option_has_help_with_its_default():
    for name, parser in subparsers().items():
        for action in parser._actions:
            if not action.option_strings or action.dest == "help":
                continue
            text = action.help or ""
            assert "default" in text or "required" in text, (name, action.option_strings)
            if action.default not in (None, False) and not action.required:
                shown = (f"{action.default:g}" if isinstance(action.default, float)
                         else str(action.default))
                assert re.search(rf"\(default:? {re.escape(shown)}", text), (
                    name, action.option_strings, text)


def test_choices_are_the_options_module_tuples():
    commands = subparsers()
    by_dest = {a.dest: a for a in commands["run"]._actions}
    assert by_dest["method"].choices is options.METHODS
    assert by_dest["switching"].choices is options.SWITCHING
    assert by_dest["linear_solver"].choices is options.LINEAR_SOLVERS
    mk = {a.dest: a for a in commands["make-tissue"]._actions}
    assert mk["shape"].choices is options.SHAPES
    assert mk["packing"].choices is options.PACKINGS
    assert {a.dest: a for a in commands["plot"]._actions}["cells"].choices is options.CELLS
    # the solver options are one definition shared by run, compare, bench and fit
    for name in ("compare", "fit"):
        dests = {a.dest: a for a in commands[name]._actions}
        assert dests["rtol"].type is by_dest["rtol"].type is cli._positive
    assert "every" in {a.dest for a in commands["bench"]._actions}


@pytest.mark.parametrize("option, value, method", [
    ("--dt", "0.1", None), ("--theta", "1", None), ("--switching", "exact", "theta"),
    ("--rtol", "1e-8", "theta"), ("--linear-solver", "dense", "theta")])
def test_an_option_of_the_other_integrator_is_refused(write_scene, tmp_path, capsys,
                                                      option, value, method):
    scene = write_scene(bar_scene(POROUS_BAR, SHORT))
    argv = ["run", str(scene), "--out", str(tmp_path / "never"), option, value]
    argv += ["--method", method] if method else []
    assert main(argv) == 2
    key, owner = option[2:].replace("-", "_"), "IDA" if method else "the theta-scheme"
    assert capsys.readouterr().err == (f"daetissue: error: {key} does not apply to method "
                                       f"'{method or 'ida'}' (it is an option of "
                                       f"{owner})\n")
    assert not (tmp_path / "never").exists()


def test_the_scenes_method_decides_which_options_apply(write_scene, tmp_path, capsys):
    scene = write_scene(bar_scene(POROUS_BAR, SHORT, solver={"method": "theta"}))
    assert main(["run", str(scene), "--out", str(tmp_path), "--atol", "1e-9"]) == 2
    assert "atol does not apply to method 'theta'" in capsys.readouterr().err
    assert main(["run", str(scene), "--out", str(tmp_path), "--dt", "0.05",
                 "--quiet"]) == 0


def test_file_system_errors_are_one_line_and_exit_2(write_scene, tmp_path, capsys):
    scene = write_scene(bar_scene(POROUS_BAR, SHORT))
    a_file = tmp_path / "taken.txt"
    a_file.write_text("x")
    cases = [
        (["run", str(scene), "--out", str(a_file)],
         f"{a_file}: --out names a file, not a directory"),
        (["run", str(scene), "--out", str(a_file / "sub")],
         f"{a_file / 'sub'}: --out: {a_file} is a file, not a directory"),
        (["make-tissue", "--cells", "20", "--out", str(tmp_path)],
         f"{tmp_path}: --out names a directory, not a file"),
        (["run", str(tmp_path)],
         f"{tmp_path}: is a directory, not a scene file (a run directory's scene is "
         f"RUN/scene.toml)"),
        (["plot", str(a_file)], f"{a_file}: no such run directory"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        assert capsys.readouterr().err == f"daetissue: error: {message}\n"
    assert a_file.read_text() == "x"


def test_an_unwritable_directory_is_refused(write_scene, tmp_path, capsys, monkeypatch):
    scene = write_scene(bar_scene(POROUS_BAR, SHORT))
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    if os.access(locked, os.W_OK):            # root writes anyway: the check still runs
        real = os.access
        monkeypatch.setattr(cli.os, "access",
                            lambda p, mode: False if Path(p) == locked else real(p, mode))
    assert main(["run", str(scene), "--out", str(locked / "run")]) == 2
    assert capsys.readouterr().err == (f"daetissue: error: {locked / 'run'}: --out: "
                                       f"{locked} is not writable\n")
    locked.chmod(0o700)
    assert not (locked / "run").exists()


def test_os_errors_while_running_are_one_line(monkeypatch, capsys):
    def refuse(args):
        raise PermissionError(13, "Permission denied", "/somewhere/series.csv")
    monkeypatch.setattr(cli, "_examples", refuse)
    monkeypatch.setattr(cli, "COMMANDS", [cli.add_examples])
    assert main(["examples"]) == 2
    assert capsys.readouterr().err == ("daetissue: error: /somewhere/series.csv: "
                                       "Permission denied\n")


@pytest.mark.parametrize("argv, message", [
    (["sweep-frequency", "S", "--points", "0"], "argument --points: 0 must be >= 1"),
    (["bench", "S", "--repeats", "0"], "argument --repeats: 0 must be >= 1"),
    (["export-vtk", "R", "--every", "-2"], "argument --every: -2 must be >= 1"),
    (["plot", "R", "--frames", "0"], "argument --frames: 0 must be >= 1"),
    (["sweep-frequency", "S", "--time", "-1"], "argument --time: -1 must be >= 0"),
    (["run", "S", "--theta", "1.5"], "argument --theta: 1.5 must be in [0, 1]"),
    (["run", "S", "--every", "inf"], "argument --every: inf must be > 0")])
def test_counts_and_ranges_are_refused(argv, message, capsys):
    with pytest.raises(SystemExit) as done:
        main(argv)
    assert done.value.code == 2
    assert capsys.readouterr().err == f"daetissue: error: {message}\n"


def test_examples_lists_shows_and_copies_the_shipped_scenes(tmp_path, capsys):
    assert main(["examples"]) == 0
    listed = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert listed == sorted(p.stem for p in (ROOT / "models").glob("*.toml"))
    assert main(["examples", "active_ramp_hold"]) == 0
    shipped = ROOT / "models" / "active_ramp_hold.toml"
    assert capsys.readouterr().out == shipped.read_text()
    out = tmp_path / "mine"
    assert main(["examples", "fluidisation_monolayer", "--copy", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["fluidisation_monolayer.toml",
                                                     "monolayer_cells.csv"]
    scene = daetissue.load_scene(out / "fluidisation_monolayer.toml")   # reads the CSV
    assert scene.geometry.n_nodes == 300
    capsys.readouterr()
    assert main(["examples", "fluidisation_monolayer", "--copy", str(out)]) == 2
    clash = out / "fluidisation_monolayer.toml"
    assert capsys.readouterr().err == (f"daetissue: error: {clash}: exists; not "
                                       f"overwritten (copy into an empty directory)\n")
    assert main(["examples", "nope"]) == 2
    err = capsys.readouterr().err
    assert "examples: no scene 'nope' (the scenes: active_ramp_hold" in err
    every = tmp_path / "all"
    assert main(["examples", "--copy", str(every)]) == 0
    assert {p.name for p in every.iterdir()} == {p.name for p in (ROOT / "models").iterdir()
                                                  if p.suffix in (".toml", ".csv")}


def test_the_wheel_ships_the_scenes_license_and_every_subpackage(tmp_path):
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps",
                           "-w", str(tmp_path), "-q"],
                          cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    wheel = next(tmp_path.glob("daetissue-*.whl"))
    assert wheel.name.startswith(f"daetissue-{daetissue.__version__}-")
    names = set(zipfile.ZipFile(wheel).namelist())
    for scene in (ROOT / "models").iterdir():
        assert f"daetissue/examples/{scene.name}" in names
    packages = {str(p.parent.relative_to(ROOT)) for p in (ROOT / "daetissue").rglob(
        "__init__.py")}
    for package in packages:
        assert f"{package}/__init__.py" in names, f"{package} is missing from the wheel"
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE")
               for n in names)
    assert "MIT License" in (ROOT / "LICENSE").read_text()
    # installed from the wheel, away from the source tree, the scenes are found there
    target = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q",
                           "--target", str(target), str(wheel)], capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    env = dict(os.environ, PYTHONPATH=str(target))
    done = subprocess.run([sys.executable, "-c", "import daetissue.apps.examples as e; "
                           "print(e.examples_dir()); print(len(e.list_examples()))"],
                          cwd=tmp_path, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    where, count = done.stdout.split()
    assert Path(where) == target / "daetissue" / "examples"
    assert int(count) == len(list((ROOT / "models").glob("*.toml")))


def test_scipy_rows_of_bench_count_their_steps(write_scene):
    from daetissue.apps.bench import scipy_point

    scene = daetissue.scene_from_dict(bar_scene({"type": "active", "k": 1.0, "gamma": 0.5},
                                                SHORT, {"every": 0.1}))
    reference = daetissue.simulate(scene, rtol=1e-10, atol=1e-13)
    loose, tight = (scipy_point(scene, reference, "LSODA", rtol, repeats=1)
                    for rtol in (1e-4, 1e-8))
    assert loose.status == tight.status == "ok"
    assert 0 < loose.steps < tight.steps


def test_help_builds_every_parser_without_the_numerical_stack():
    """``daetissue --help`` (and each command's) imports no numpy, scipy or casadi: the
    commands' parsers are built in apps/cli.py and their modules imported when a
    command runs (issue 18: --help under 0.3 s)."""
    code = ("import sys; from daetissue.apps.cli import build_parser; "
            "p = build_parser(); "
            "heavy = sorted(m for m in ('numpy', 'scipy', 'casadi', 'matplotlib') "
            "if m in sys.modules); print(','.join(heavy))")
    root = Path(daetissue.__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(root)}, check=True)
    assert out.stdout.strip() == ""
