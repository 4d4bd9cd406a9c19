"""What identifies a deep training's or a policy search's run — its cache key — and the record
of a finished one, found without importing Lightning (3–4 s): a benchmark or a sweep rerun
whose every training is done reads their records and trains nothing, so it need not pay for the
trainer (:meth:`deepksoc.pipeline.problem.Problem.train`, ``.search``). The runs themselves,
and every check a run that is not finished makes, are :mod:`deepksoc.pipeline.training`'s."""

from __future__ import annotations

import logging
from pathlib import Path

from omegaconf import DictConfig

from deepksoc.data import format as data_format
from deepksoc.pipeline import cache

# settings that change no run's result: not in its key
IGNORES = ("train.resume", "search.resume", "trainer.enable_progress_bar", "train.objective")
PATHS = ("best", "last", "gain", "tb_dir", "dataset")  # a record's entries that are paths


def train_key(cfg: DictConfig, dataset_sha256: dict) -> str:
    """A training's key: its settings and its dataset by content (a moved or copied dataset
    trains nothing again)."""
    return cache.key("train", cfg, ignore=(*IGNORES, "train.data_path"),
                     inputs={"dataset": dataset_sha256})


def search_key(cfg: DictConfig) -> str:
    return cache.key("search", cfg, ignore=IGNORES)


def result(record: dict) -> dict:
    """A finished run's record with its paths as :class:`~pathlib.Path`."""
    return {k: (Path(v) if k in PATHS and v is not None else v) for k, v in record.items()}


def finished_train(cfg: DictConfig, run_dir: Path) -> dict | None:
    """The result of the training ``cfg`` finished in ``run_dir``, or None where this cannot
    tell without the trainer (no dataset path, no finished run of exactly this key, a resume
    asked for): the training step then decides, and makes every check."""
    if cfg.train.resume or not cfg.train.data_path:
        return None
    try:
        meta = data_format.read_meta(Path(cfg.train.data_path))
    except Exception:  # noqa: BLE001 - unreadable: the training step says why
        return None
    if not isinstance(meta.get("sha256"), dict):
        return None
    return _finished(run_dir, "train", train_key(cfg, meta["sha256"]))


def finished_search(cfg: DictConfig, run_dir: Path) -> dict | None:
    """:func:`finished_train`'s for a policy search."""
    if cfg.search.resume:
        return None
    return _finished(run_dir, "search", search_key(cfg))


def _finished(run_dir: Path, step: str, key: str) -> dict | None:
    record = cache.finished_exactly(run_dir, step, key)
    if record is None:
        return None
    logging.getLogger(f"deepksoc.{step}").info("%s: %s holds this run, finished; reusing it",
                                               step, run_dir)
    return result(record)
