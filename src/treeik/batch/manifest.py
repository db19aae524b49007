"""The manifest: an append-only journal (JSON lines) of a batch's tasks, for resume and audit.

The first line records the job (kind, settings, their hash); each later line one settled
attempt: ``{"key", "input_hash", "settings_hash", "status", "attempts", "seconds", "error"}``
with status ``done``, ``retry`` or ``failed``. The last line of a key wins. A line is appended
only after the task's outputs were renamed into place, so ``done`` implies complete outputs; a
line torn by a kill is ignored on reading. Appending keeps the cost of recording one task
constant (a rewritten JSON file would cost the whole batch each time).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from treeik.batch.jobs import Job, Task
from treeik.jsonio import dumps

MANIFEST_NAME = "manifest.jsonl"


class Manifest:
    """The journal at ``path``; :meth:`open` reads what an earlier run recorded."""

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self.records: dict[str, dict[str, Any]] = {}
        self._file: Any = None

    def open(self, job: Job) -> Manifest:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records = read_records(self.path)
        self._settings_hash = job.settings_hash()
        torn = (
            self.path.exists() and self.path.stat().st_size > 0 and not _ends_in_newline(self.path)
        )
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        if torn:  # end the torn line, so that the next record starts a line of its own
            self._file.write("\n")
        self._append(
            {
                "job": job.kind,
                "settings": job.settings(),
                "settings_hash": self._settings_hash,
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            }
        )
        return self

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> Manifest:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def is_done(self, task: Task) -> bool:
        """Done earlier with the same inputs and settings."""
        r = self.records.get(task.key)
        return (
            r is not None
            and r.get("status") == "done"
            and r.get("input_hash") == task.input_hash
            and r.get("settings_hash") == self._settings_hash
        )

    def record(
        self,
        task: Task,
        status: str,
        attempts: int,
        seconds: float,
        error: str = "",
        worker: str = "",
        extra: dict[str, Any] | None = None,
    ) -> None:
        rec = {
            "key": task.key,
            "input_hash": task.input_hash,
            "settings_hash": self._settings_hash,
            "status": status,
            "attempts": attempts,
            "seconds": seconds,
            "error": error,
            "worker": worker,
            **(extra or {}),
        }
        self.records[task.key] = rec
        self._append(rec)

    def _append(self, rec: dict[str, Any]) -> None:
        self._file.write(dumps(rec) + "\n")
        self._file.flush()


def read_records(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """The last record of each task key in a manifest (empty if there is none).

    A line that is not a JSON object, torn by a kill or damaged (not UTF-8, say), is skipped:
    its task counts as not done and is run again, which is always safe.
    """
    records: dict[str, dict[str, Any]] = {}
    try:
        f = open(path, "rb")  # noqa: SIM115 - bytes: one damaged line spoils only itself
    except FileNotFoundError:
        return records
    with f:
        for line in f:
            try:
                rec = json.loads(line.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError):
                continue
            if isinstance(rec, dict) and "key" in rec:
                records[str(rec["key"])] = rec
    return records


def _ends_in_newline(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1) == b"\n"
