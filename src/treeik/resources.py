"""The bundled MJCF models and scenario files: package data found through ``importlib.resources``.

In the repository they live in the top-level ``models/`` and ``scenarios/`` folders; the build
maps those folders onto the packages ``treeik.models`` and ``treeik.scenarios`` (see
``pyproject.toml``), so a wheel carries them and an editable install reads them in place.
"""

from __future__ import annotations

import os
import stat
from importlib import resources
from pathlib import Path

from treeik.errors import ScenarioError, closest_first


def _package_dir(package: str) -> Path | None:
    """The folder of a data package on disk (``None`` when it is missing or not a folder)."""
    try:
        folder = resources.files(package)
    except ModuleNotFoundError:
        return None
    # Wheels and editable installs unpack to real folders; MuJoCo needs real file paths.
    path = Path(str(folder))
    return path if path.is_dir() else None


def models_dir() -> Path | None:
    """Folder of the bundled MJCF models (``$TREEIK_MODELS`` overrides it)."""
    env = os.environ.get("TREEIK_MODELS")
    if env:
        return Path(env)
    return _package_dir("treeik.models")


def scenarios_dir() -> Path | None:
    """Folder of the bundled scenario files."""
    return _package_dir("treeik.scenarios")


def _stems(folder: Path | None, suffix: str) -> list[str]:
    return sorted(p.stem for p in folder.glob(f"*{suffix}")) if folder is not None else []


def bundled_models() -> list[str]:
    """Names of the bundled models, e.g. ``['humanoid', 'planar_2r', 'seed_tree']``."""
    return _stems(models_dir(), ".xml")


def bundled_model(name: str) -> Path | None:
    """The MJCF file of the bundled model ``name``, or ``None``."""
    folder = models_dir()
    path = folder / f"{name}.xml" if folder is not None else None
    return path if path is not None and path.is_file() else None


def bundled_scenarios() -> list[str]:
    """Names of the bundled scenarios, e.g. ``['2r_circle', ..., 'tree_three_effectors']``."""
    return _stems(scenarios_dir(), ".toml")


def _file_kind(mode: int) -> str:
    for test, kind in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a named pipe"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return kind
    return "not a regular file"


def scenario_path(spec: str | os.PathLike[str]) -> Path:
    """A scenario argument as a file: an existing path, else the bundled scenario of that name.

    ``2r_circle`` and ``2r_circle.toml`` name the bundled file when no such file exists here.
    Every command and :func:`treeik.scenario.load_scenario` resolve scenarios through this.

    Raises:
        ScenarioError: one line: neither a file nor a bundled name (with the closest bundled
            names), a missing ``scenarios/NAME.toml`` whose NAME is bundled (pass the name), or
            a path that is not a regular file (a directory, ``/dev/zero``, a pipe).
    """
    text = os.fspath(spec)
    path = Path(text)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        mode = None
    except OSError as exc:  # permission, a loop of links, a name too long
        raise ScenarioError(f"{text}: cannot read: {exc.strerror or exc}") from None
    if mode is not None:
        if not stat.S_ISREG(mode):
            raise ScenarioError(f"{text}: {_file_kind(mode)}, not a scenario file")
        return path
    names = bundled_scenarios()
    stem = path.stem if path.suffix == ".toml" else path.name
    hint = "; `treeik list scenarios` lists the bundled ones"
    if len(path.parts) == 1 and stem in names:
        return scenarios_dir() / f"{stem}.toml"  # type: ignore[operator]
    if len(path.parts) > 1:
        if path.suffix == ".toml" and stem in names:
            raise ScenarioError(
                f"{text}: scenario file not found; {stem} is a bundled scenario: pass its name "
                f"({stem}) instead of a path"
            )
        raise ScenarioError(f"{text}: scenario file not found{hint}")
    near = closest_first(stem, names, limit=3) if names else "(none found)"
    raise ScenarioError(
        f"{text}: scenario file not found, nor a bundled scenario; bundled scenarios, closest "
        f"first: {near}{hint}"
    )
