"""The scenes shipped with daetissue (``daetissue examples``).

In a wheel they are the package data ``daetissue/examples`` (``pyproject.toml`` maps
that package onto the repository's ``models/``); in a source tree, or an editable
install made before that mapping, they are ``models/`` beside the package.
"""

import importlib.util
from pathlib import Path
import shutil
import tomllib

from ..errors import DaetissueError


def examples_dir() -> Path:
    """The directory holding the shipped scenes (``*.toml``) and the files they read."""
    try:
        spec = importlib.util.find_spec("daetissue.examples")
    except ModuleNotFoundError:
        spec = None
    for where in (spec.submodule_search_locations or []) if spec else []:
        if any(Path(where).glob("*.toml")):
            return Path(where)
    source = Path(__file__).resolve().parents[2] / "models"
    if source.is_dir():
        return source
    raise DaetissueError("the shipped scenes are missing from this installation "
                         "(no daetissue/examples and no models/ directory)")


def list_examples() -> list[str]:
    """The names (file stems) of the shipped scenes, sorted."""
    return sorted(p.stem for p in examples_dir().glob("*.toml"))


def example_path(name: str) -> Path:
    """The file of the shipped scene ``name`` (with or without ``.toml``)."""
    stem = name[:-5] if name.endswith(".toml") else name
    path = examples_dir() / f"{stem}.toml"
    if not path.is_file():
        raise DaetissueError(f"examples: no scene {name!r} (the scenes: "
                             f"{', '.join(list_examples())})")
    return path


def describe(name: str) -> str:
    """The first line of the scene's leading comment (what it reproduces)."""
    for line in example_path(name).read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").rstrip(":, ")
        if line.strip():
            break
    return ""


def _files_read(path: Path) -> list[Path]:
    """The shipped files that a scene names (cell centres, start states, tables)."""
    found = []

    def walk(value):
        if isinstance(value, dict):
            for v in value.values():
                walk(v)
        elif isinstance(value, list):
            for v in value:
                walk(v)
        elif isinstance(value, str) and (path.parent / value).is_file():
            found.append(path.parent / value)

    walk(tomllib.loads(path.read_text()))
    return found


def copy_examples(out: Path, names: list[str] | None = None) -> list[Path]:
    """Copy the scenes ``names`` (default: all) and the files they read into ``out``.

    Parameters
    ----------
    out : Path
        Directory, created if needed.  Existing files are not overwritten.
    names : list of str, optional
        Scene names as :func:`list_examples` gives them.

    Returns
    -------
    list of Path
        The files written.
    """
    scenes = [example_path(n) for n in (names or list_examples())]
    files = list(dict.fromkeys(scenes + [f for s in scenes for f in _files_read(s)]))
    targets = [Path(out) / f.name for f in files]
    clash = [t for t in targets if t.exists()]
    if clash:
        raise DaetissueError(f"{clash[0]}: exists; not overwritten (copy into an empty "
                             f"directory)")
    Path(out).mkdir(parents=True, exist_ok=True)
    for f, t in zip(files, targets):
        shutil.copyfile(f, t)
    return targets
