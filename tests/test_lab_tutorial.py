"""docs/tutorial.md: its data are what studies/make_tutorial_data.py makes, and its
quick form gives the numbers the page quotes (issue 16, Build 3)."""

import importlib.util
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
TUTORIAL = ROOT / "docs" / "tutorial"


def _module(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_shipped_tutorial_data_are_what_the_script_makes():
    import tifffile

    make = _module(ROOT / "studies" / "make_tutorial_data.py", "make_tutorial_data")
    image, rng = make.label_image(48, 3)
    np.testing.assert_array_equal(tifffile.imread(TUTORIAL / "monolayer_labels.tif"), image)
    t, pct = make.stretch_trace(rng)
    shipped = np.loadtxt(TUTORIAL / "stretch_trace.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(shipped, np.column_stack([t, pct]), atol=5e-5)
    # 48 cells and 3 specks of debris, in shuffled order
    labels, areas = np.unique(image[image > 0], return_counts=True)
    np.testing.assert_array_equal(labels, np.arange(1, 52))
    np.testing.assert_array_equal(areas[48:], 3)
    assert areas[:48].min() > 20


def test_the_tutorial_quick_form_gives_the_numbers_of_its_page(tmp_path):
    afternoon = _module(TUTORIAL / "afternoon.py", "afternoon")
    numbers = afternoon.afternoon(tmp_path, quick=True)
    assert numbers["cells"] == 48               # every cell, the debris dropped
    for name, truth in afternoon.TRUTH.items():  # the fit finds what made the data
        lo, hi = numbers["fit"]["absolute"][name]["ci95"]
        assert lo < truth < hi, (name, lo, hi)
    assert (tmp_path / "moduli.png").stat().st_size > 0
    page = (ROOT / "docs" / "tutorial.md").read_text()
    for line in afternoon.summary(numbers).splitlines():
        assert line in page, line
