"""A quick form of studies/mutants.py: three deliberate errors, each caught by the test
that the full run (docs/testing.md) found to catch it, and the unpatched copy passing
that same test -- so that "caught" means the mutation, not the copying."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("mutants", ROOT / "studies" / "mutants.py")
mutants = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mutants)
BY_NAME = {m.name: m for m in mutants.MUTANTS}

POROUS_GRID = "tests/test_reference_solver.py::test_porous_3x3_grid_matches_the_reference"
MAXWELL_HOLD = "tests/test_rheology.py::test_linear_maxwell_hold_matches_3_38"
ACTIVE_RAMP = "tests/test_closed_forms.py::test_active_ramp_and_hold_match_3_36_and_3_37"


def test_the_unpatched_copy_passes_the_tests_used_below():
    caught, by, _ = mutants.run_suite(None, [POROUS_GRID, MAXWELL_HOLD, ACTIVE_RAMP], (), 300)
    assert not caught, by


@pytest.mark.parametrize("name, test", [("c2_swapped", POROUS_GRID),
                                        ("maxwell_eta_multiplies", MAXWELL_HOLD),
                                        ("force_direction", ACTIVE_RAMP)])
def test_mutant_is_caught(name, test):
    caught, by, _ = mutants.run_suite(BY_NAME[name], [test], (), 300)
    assert caught and by == test


def test_a_missing_anchor_stops_the_script(capsys):
    broken = mutants.Mutant("broken", "", mutants.LAWS, (("no such text", "x"),))
    with pytest.raises(SystemExit) as info:
        mutants.patch((ROOT / mutants.LAWS).read_text(), broken)
    assert info.value.code == 2
    assert capsys.readouterr().err == ("mutants: broken: anchor 'no such text' found 0 "
                                       "times in daetissue/model/laws.py (expected once): "
                                       "update the mutant\n")


def test_every_anchor_of_every_mutant_is_found_once():
    for m in mutants.MUTANTS:
        text = (ROOT / m.file).read_text()
        assert mutants.patch(text, m) != text, m.name
