"""Batches across cores and machines: many IK problems or motion clips, one task per chunk or clip.

:func:`solve_batch` solves a targets file; :func:`run_batch` runs any :class:`Job`'s tasks on
an executor (:func:`make_executor`: a local process pool by default, or Ray), with a manifest,
resume, one retry per task, atomic outputs, a progress bar and a :class:`Summary`.
"""

from treeik.batch.engine import Summary, make_executor, run_batch
from treeik.batch.jobs import Job, Task
from treeik.batch.manifest import Manifest
from treeik.batch.solve import solve_batch

__all__ = ["Job", "Manifest", "Summary", "Task", "make_executor", "run_batch", "solve_batch"]
