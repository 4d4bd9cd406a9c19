"""One table per sweep: a Hydra callback (``hydra.callbacks.sweep_summary`` in each entry
point's config) that writes ``sweep_summary.csv`` into the sweep folder when a ``-m`` run ends.

Each job leaves ``job.json`` in its folder as it ends (its overrides, status and the value it
returned: what an Optuna sweeper minimises), in the process that ran it, so that parallel and
remote launchers work alike; at the end the callback reads those and each job's ``step.json``
(its metrics and best checkpoint) into one row per job, the lowest value marked best.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobStatus
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig

from deepksoc._atomic import atomic_write
from deepksoc.pipeline import cache

log = logging.getLogger("deepksoc.sweep")
JOB_FILE = "job.json"
SUMMARY_FILE = "sweep_summary.csv"


class SweepSummary(Callback):
    """Writes ``<sweep dir>/sweep_summary.csv``: job, overrides, status, value, each metric the
    job's step recorded, its checkpoint, its folder, and which job was best."""

    def on_job_end(self, config: DictConfig, job_return, **kwargs: Any) -> None:
        if HydraConfig.get().mode != RunMode.MULTIRUN:
            return
        folder = Path(HydraConfig.get().runtime.output_dir)
        record = {"job": HydraConfig.get().job.num, "overrides": list(job_return.overrides),
                  "status": job_return.status.name, "value": None, "error": None}
        if job_return.status == JobStatus.COMPLETED:
            value = job_return.return_value
            record["value"] = float(value) if isinstance(value, (int, float)) else None
        else:
            record["error"] = f"{type(job_return._return_value).__name__}: {job_return._return_value}"
        atomic_write(folder / JOB_FILE, lambda fh: fh.write(json.dumps(record, indent=1)), "w")

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep = Path(config.hydra.sweep.dir)
        path = write_summary(sweep)
        if path is not None:
            log.info("sweep summary: %s", path)


def write_summary(sweep: Path) -> Path | None:
    """``sweep_summary.csv`` of the jobs under ``sweep`` (their ``job.json``), or None if none."""
    rows = []
    for job_file in sorted(Path(sweep).glob(f"*/{JOB_FILE}")):
        record = json.loads(job_file.read_text())
        result = cache.result(job_file.parent)
        metrics = result.get("metrics", {}) if isinstance(result.get("metrics"), dict) else {}
        rows.append({"job": record["job"], "overrides": " ".join(record["overrides"]),
                     "status": record["status"], "value": record["value"],
                     **{f"metric.{k}": v for k, v in sorted(metrics.items())},
                     "checkpoint": result.get("best", ""), "folder": str(job_file.parent),
                     "error": record.get("error") or ""})
    if not rows:
        return None
    rows.sort(key=lambda r: r["job"])
    scored = [r for r in rows if isinstance(r["value"], float) and math.isfinite(r["value"])]
    best = min(scored, key=lambda r: r["value"]) if scored else None
    for r in rows:
        r["best"] = r is best
    columns = list(dict.fromkeys(k for r in rows for k in r))
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, restval="")
    writer.writeheader()
    writer.writerows(rows)
    out = Path(sweep) / SUMMARY_FILE
    atomic_write(out, lambda fh: fh.write(text.getvalue()), "w")
    if best is not None:
        log.info("best: job %s (%s), value %.6g, checkpoint %s", best["job"], best["overrides"],
                 best["value"], best["checkpoint"] or "-")
    return out
