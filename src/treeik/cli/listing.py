"""``treeik list``: the bundled models and scenarios, by the names every command accepts."""

from __future__ import annotations

import argparse

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

from treeik.resources import bundled_models, bundled_scenarios, models_dir, scenarios_dir

WHAT = ("models", "scenarios")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "list",
        help="list the bundled models and scenarios (their names work as MODEL and SCENARIO)",
        description=(
            "List the models and scenario files shipped with treeik. Every command taking a "
            "MODEL or a scenario accepts these names as well as file paths: a path that exists "
            "is used first, else the bundled file of that name (treeik drag planar_2r "
            "--scenario 2r_circle; load_scenario('2r_circle') in Python). treeik retarget "
            "--robot and treeik map also take gymnasium_humanoid: gymnasium's MuJoCo humanoid, "
            "read from the installed gymnasium package (pip install gymnasium)."
        ),
    )
    p.add_argument(
        "what",
        nargs="?",
        choices=WHAT,
        help="only the models or only the scenarios (default: both)",
    )
    p.set_defaults(func=run_list)


def _summary(path: object) -> tuple[str, str]:
    """A bundled scenario's model and description, read without validating it (it is ours)."""
    try:
        with open(path, "rb") as f:  # type: ignore[call-overload]
            data = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        return "?", f"(unreadable: {exc})"
    return str(data.get("model", "?")), " ".join(str(data.get("description", "")).split())


def model_lines() -> list[str]:
    names = bundled_models()
    if not names:
        return ["models: (none found)"]
    return [f"models ({models_dir()}):"] + [f"  {n}" for n in names]


def scenario_lines() -> list[str]:
    names, folder = bundled_scenarios(), scenarios_dir()
    if not names or folder is None:
        return ["scenarios: (none found)"]
    rows = [(n, *_summary(folder / f"{n}.toml")) for n in names]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    return [f"scenarios ({folder}), with their model:"] + [
        f"  {n:<{w0}}  {m:<{w1}}  {d}".rstrip() for n, m, d in rows
    ]


def run_list(args: argparse.Namespace) -> int:
    lines: list[str] = []
    if args.what in (None, "models"):
        lines += model_lines()
    if args.what in (None, "scenarios"):
        lines += scenario_lines()
    print("\n".join(lines))
    return 0
