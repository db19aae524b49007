"""Batches across cores and machines: many IK problems or motion clips, one task per chunk or clip.

:func:`solve_batch` solves a targets file; :func:`run_batch` runs any :class:`Job`'s tasks on
an executor (:func:`make_executor`: a local process pool by default, or Ray), with a manifest,
resume, one retry per task, atomic outputs, a progress bar and a :class:`Summary`.

The names are re-exported lazily (PEP 562), as in :mod:`treeik.solvers`: the command line
builds its parsers without importing MuJoCo or the solvers.
"""

from __future__ import annotations

from treeik.lazy import lazy_exports

_LAZY = {
    "Summary": "treeik.batch.engine",
    "make_executor": "treeik.batch.engine",
    "run_batch": "treeik.batch.engine",
    "Job": "treeik.batch.jobs",
    "Task": "treeik.batch.jobs",
    "Manifest": "treeik.batch.manifest",
    "solve_batch": "treeik.batch.solve",
}

__all__ = sorted(_LAZY)


__getattr__, __dir__ = lazy_exports(__name__, _LAZY, globals())
