"""The motion formats a retargeted clip is written in, one module of this package per format.

``treeik retarget --format NAME`` (repeatable) writes the clip in each format named, into the
clip's folder beside ``metrics.json``; the default is ``treeik``. Units are metres, radians and
seconds, Z up, in every format; what differs is the layout, the quaternion order, the joint
order and the frame rate:

* ``treeik``: ``motion.npz`` and ``motion.csv``, qpos with keypoints and contacts; wxyz, the
  model's qpos order, the clip's own rate.
* ``csv``: ``motion_unitree.csv``, Unitree's and BeyondMimic's rows (base position, base
  quaternion, joints); **xyzw**, the joint order, 30 Hz.
* ``mjlab``: ``motion_mjlab.npz``, mjlab's ``joint_pos``/``joint_vel`` and world-frame
  ``body_pos_w``/``body_quat_w``/``body_lin_vel_w``/``body_ang_vel_w``; wxyz, the joint order,
  50 Hz.
* ``gmr``: ``motion_gmr.pkl``, GMR's dict (``fps``, ``root_pos``, ``root_rot``, ``dof_pos``,
  ``local_body_pos``, ``link_body_list``); **xyzw**, the qpos order, the clip's own rate.

``--fps HZ`` sets the rate of every chosen format but ``treeik`` (which keeps the solved frames
with their keypoints and contacts); ``--joint-order FILE`` (one joint name a line) or
``--joint-order actuators`` sets the joint order of ``csv`` and ``mjlab`` (by default the
model's qpos order). Resampling and velocities: :mod:`treeik.retarget.robot_clip`. Each
format's module documents its fields one by one (``python -m pydoc
treeik.retarget.formats.mjlab``).

Each module ``treeik/retarget/formats/NAME.py`` (``_NAME.py``: not a format) defines
``FORMAT = Format(name="NAME", ...)``: the files it writes into the clip's folder, its default
frame rate, whether ``--fps`` and ``--joint-order`` apply, and ``write(clip, file, fh)``
(``clip`` a :class:`~treeik.retarget.robot_clip.RobotClip`: the motion at the format's rate,
its velocities and body states). The registry finds the modules by listing this package (no
import), so adding a format is adding one file; ``treeik retarget --format NAME`` and
:func:`treeik.retarget.output.write_outputs` then know it.

This module imports nothing heavy (the CLI lists the names before NumPy loads).
"""

from __future__ import annotations

import functools
import importlib
import pkgutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, BinaryIO

from treeik.errors import MotionError

if TYPE_CHECKING:
    from treeik.model import RobotModel
    from treeik.retarget.robot_clip import JointOrder, RobotClip

__all__ = ["DEFAULT_FORMATS", "Format", "check_formats", "get", "names"]

#: What a clip is written as when no format is asked for: treeik's own motion.npz / motion.csv.
DEFAULT_FORMATS = ("treeik",)


@dataclass(frozen=True)
class Format:
    """One output format.

    Attributes:
        name: What ``--format`` calls it (also its module's name).
        files: The files it writes into the clip's folder.
        doc: One line for ``--help`` and the docs.
        write: ``write(clip, file, fh)`` writes ``file`` (one of ``files``) into the binary
            handle ``fh``.
        fps: Its default frame rate [Hz]; None: the clip's own.
        resamples: Whether ``--fps`` applies (False: the clip's solved frames, as they are).
        joint_order: Whether ``--joint-order`` applies (False: the model's qpos order).
        check: ``check(model, order)`` raises (MotionError, one line) what ``write`` would
            for this robot and joint order, before anything is solved; None: nothing to check.
    """

    name: str
    files: tuple[str, ...]
    doc: str
    write: Callable[[RobotClip, str, BinaryIO], None]
    fps: float | None = None
    resamples: bool = True
    joint_order: bool = False
    check: Callable[[RobotModel, JointOrder], None] | None = None


def names() -> list[str]:
    """Every format's name, sorted: the modules of this package (found without importing
    them) but those whose names start with ``_``."""
    return list(_names())


@functools.cache
def _names() -> tuple[str, ...]:  # one listing of the package per process
    return tuple(sorted(m.name for m in pkgutil.iter_modules(__path__) if m.name[0] != "_"))


def get(name: str) -> Format:
    """The format called ``name``; MotionError (one line listing the formats) if none is."""
    if name not in _names():
        raise MotionError(f"unknown output format {name!r}; formats: {', '.join(names())}")
    fmt = importlib.import_module(f"{__name__}.{name}").FORMAT
    if not isinstance(fmt, Format) or fmt.name != name:  # a module's own mistake, said plainly
        raise MotionError(f"{__name__}.{name}: FORMAT must be a Format named {name!r}")
    return fmt


def check_formats(requested: Iterable[str] | None) -> tuple[Format, ...]:
    """The formats asked for, each once in the order first named (None or empty: the
    default); MotionError naming the first unknown one."""
    wanted = list(dict.fromkeys(requested or ())) or list(DEFAULT_FORMATS)
    return tuple(get(n) for n in wanted)
