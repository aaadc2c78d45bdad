"""The documentation site builds from docs/ and the docstrings in strict mode (a broken
link, a missing anchor or an unresolved API reference fails)."""

from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_site_builds_in_strict_mode(tmp_path):
    pytest.importorskip("mkdocs", reason="the docs extra is not installed")
    pytest.importorskip("mkdocstrings", reason="the docs extra is not installed")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict",
                           "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    # the reference is made from the docstrings, parameters included
    assert "daetissue.results.dataset.to_xarray" in api
    assert "result_or_run" in api and "Integrate" in api
    for page in ("cli", "pictures", "datasets", "scenes", "fitting"):
        assert (tmp_path / "site" / page / "index.html").exists()
