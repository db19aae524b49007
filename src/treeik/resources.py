"""The bundled MJCF models and scenario files: package data found through ``importlib.resources``.

In the repository they live in the top-level ``models/`` and ``scenarios/`` folders; the build
maps those folders onto the packages ``treeik.models`` and ``treeik.scenarios`` (see
``pyproject.toml``), so a wheel carries them and an editable install reads them in place.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from treeik.errors import ScenarioError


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


def scenario_path(spec: str | os.PathLike[str]) -> Path:
    """A scenario argument as a file: an existing path, else the bundled scenario of that name.

    ``2r_circle`` and ``2r_circle.toml`` name the bundled file when no such file exists here.

    Raises:
        ScenarioError: neither a file nor a bundled scenario; the message lists the bundled names.
    """
    text = os.fspath(spec)
    path = Path(text)
    if path.exists() or len(path.parts) != 1:
        return path
    stem = path.stem if path.suffix == ".toml" else text
    folder = scenarios_dir()
    if folder is not None and (folder / f"{stem}.toml").is_file():
        return folder / f"{stem}.toml"
    raise ScenarioError(
        f"{text}: scenario file not found, nor a bundled scenario; bundled scenarios: "
        f"{', '.join(bundled_scenarios()) or '(none found)'}"
    )
