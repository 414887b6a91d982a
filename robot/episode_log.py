"""The on-disk log of real strokes: one JSON line per stroke, appended and fsync'ed as the
stroke ends, so a crash or a power cut loses nothing that was played (a person's time with the
robot is the scarcest resource) and a torn last line is detected and dropped.

Each record: ``index`` (0, 1, 2, ... with no gap), ``observation`` (the agent's input),
``action`` (the 10-number HitAction), ``plan`` (feasible, reason, sigma, duration), ``outcome``
(hit, returned, landing point, distance, termination, stop reason) and ``reward``.
Fine-tuning resumes from the log plus its last checkpoint (``robot.world``: episodes the log
holds beyond the checkpoint are served from the log, not played again).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


class EpisodeLog:
    """Append-only stroke log at ``path`` (JSON lines)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records = self._read()

    def _read(self) -> list[dict[str, Any]]:
        if not self.path.is_file():
            return []
        out: list[dict[str, Any]] = []
        raw = self.path.read_bytes()
        lines = raw.split(b"\n")
        good = 0
        for i, line in enumerate(lines):
            if not line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                if i == len(lines) - 1:  # a torn last line (the crash hit mid-write)
                    log.warning("episode log %s: dropping a torn last line", self.path)
                    break
                raise ValueError(f"episode log {self.path}: line {i + 1} is corrupt") from None
            if rec.get("index") != len(out):
                raise ValueError(
                    f"episode log {self.path}: line {i + 1} has index {rec.get('index')}, "
                    f"expected {len(out)}"
                )
            out.append(rec)
            good += len(line) + 1
        if good < len(raw):  # cut the torn tail so the next append starts a clean line
            with open(self.path, "r+b") as f:
                f.truncate(good)
                f.flush()
                os.fsync(f.fileno())
        return out

    def __len__(self) -> int:
        return len(self.records)

    def append(self, record: dict[str, Any]) -> dict[str, Any]:
        """Write one stroke (its ``index`` is set here) and fsync before returning."""
        rec = {"index": len(self.records), **record}
        line = json.dumps(rec, allow_nan=True) + "\n"
        with open(self.path, "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
        self.records.append(rec)
        return rec
