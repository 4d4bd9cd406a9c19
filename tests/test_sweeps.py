"""The sweep summary (deepksoc.pipeline.sweeps): one row per job of a ``-m`` run from the
records its jobs leave, the best marked (a real joblib sweep: tests/test_train_configs.py)."""

import csv
import json

from deepksoc.pipeline import cache, sweeps


def _job(sweep, num, overrides, status="COMPLETED", value=None, result=None, error=None):
    folder = sweep / str(num)
    folder.mkdir(parents=True)
    (folder / sweeps.JOB_FILE).write_text(json.dumps(
        {"job": num, "overrides": overrides, "status": status, "value": value, "error": error}))
    if result is not None:
        cache.mark(folder, "train", "key", {k: (v(folder) if callable(v) else v)
                                            for k, v in result.items()})
    return folder


def test_the_summary_marks_the_lowest_value_best_and_keeps_failed_jobs(tmp_path):
    _job(tmp_path, 0, ["model.lr=0.1"], value=0.5,
         result={"metrics": {"val_multistep": 0.5}, "best": "/runs/0/best.ckpt"})
    _job(tmp_path, 1, ["model.lr=0.01"], value=0.2,
         result={"metrics": {"val_multistep": 0.2, "epochs": 3},
                 "best": lambda folder: folder / "checkpoints" / "best.ckpt"})  # recorded relative
    _job(tmp_path, 2, ["model.lr=10"], status="FAILED", error="FloatingPointError: nan loss")
    _job(tmp_path, 10, ["model.lr=1"], value=float("nan"))  # a NaN is never the best
    path = sweeps.write_summary(tmp_path)
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    assert [r["job"] for r in rows] == ["0", "1", "2", "10"]  # numeric order, not 0, 1, 10, 2
    assert [r["best"] for r in rows] == ["False", "True", "False", "False"]
    assert rows[1]["checkpoint"] == str(tmp_path / "1" / "checkpoints" / "best.ckpt")
    assert rows[0]["checkpoint"] == "/runs/0/best.ckpt" and rows[1]["metric.epochs"] == "3"
    assert rows[0]["metric.epochs"] == "" and rows[2]["error"].startswith("FloatingPointError")
    assert rows[1]["overrides"] == "model.lr=0.01"


def test_a_sweep_with_no_job_records_writes_nothing(tmp_path):
    assert sweeps.write_summary(tmp_path) is None
    assert not (tmp_path / sweeps.SUMMARY_FILE).exists()
