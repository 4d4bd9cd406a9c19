"""Model and gain files: torch ``weights_only`` archives of tensors and primitives, with checksums.

A model file holds ``{"format": "deepksoc-model", "format_version", "kind",
"hparams", "state", "sha256", "meta"}``; a gain file holds the gain K_Ψ, the
design report, the cost it was designed for (``Cost.record()``) and the design's other
settings, and the sha256 of the model file it was designed for, so a gain is never
silently paired with another model. Both load with
``torch.load(weights_only=True)``: no code runs on load.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path
from typing import Any

import torch

from deepksoc import filters
from deepksoc._atomic import atomic_write, readable
from deepksoc.errors import ModelFileError
from deepksoc.models.bilinear import BilinearDMDModel
from deepksoc.models.deep import DeepKoopman
from deepksoc.models.dmd import DMDModel

# kind -> class rebuilt from its primitive hyper-parameters by load_model
MODEL_KINDS = {"dmd": DMDModel, "bilinear_dmd": BilinearDMDModel, "deep": DeepKoopman}
MODEL_FORMAT_VERSION = 1
# 2: the cost and the design's settings recorded apart; version 1 files held both in "design"
GAIN_FORMAT_VERSION = 2
COST_KEYS = ("Q", "R", "uncertainty_weight", "weighting")


def _tensor_digest(state: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for k in sorted(state):
        h.update(k.encode())
        h.update(state[k].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    return atomic_write(path, lambda fh: torch.save(obj, fh))


def safe_torch_load(path: str | os.PathLike, what: str) -> Any:
    path = readable(path, what, ModelFileError)
    if not zipfile.is_zipfile(path):
        with open(path, "rb") as fh:
            start = fh.read(24)
        if start.startswith(b"PK"):
            raise ModelFileError(f"{path}: cannot be read as a {what} file: a torch archive "
                                 f"(a zip file) without its end: it may be truncated, "
                                 f"corrupted, or still being copied")
        raise ModelFileError(f"{path}: cannot be read as a {what} file: it is no torch archive "
                             f"(torch.save writes a zip file; this one starts {start!r})")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for bad archives
        first = str(exc).strip().split("\n")[0].split(". ")[0]  # torch's advice follows it
        raise ModelFileError(
            f"{path}: cannot be read as a {what} file ({type(exc).__name__}: {first}); it may "
            f"be truncated, corrupted, or contain code (only tensors and plain values load)"
        ) from exc


def save_model(model, path: str | os.PathLike, meta: dict[str, Any] | None = None) -> Path:
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    return atomic_torch_save(
        {
            "format": "deepksoc-model",
            "format_version": MODEL_FORMAT_VERSION,
            "kind": model.kind,
            "hparams": model.hparams(),
            "state": state,
            "sha256": _tensor_digest(state),
            "meta": meta or {},
        },
        path,
    )


def load_model(path: str | os.PathLike):
    """Rebuild a lifted model from a model file (DMD) or a Lightning checkpoint (deep)."""
    if Path(path).suffix == ".npz":
        raise ModelFileError(f"{path}: a dataset, not a model; fit one to it with "
                             f"python -m deepksoc.fit data_path={path} (or train one with "
                             f"python -m deepksoc.train train.data_path={path})")
    if Path(path).suffix == ".ckpt":
        return load_checkpoint(path)
    blob = safe_torch_load(path, "model")
    if not isinstance(blob, dict) or blob.get("format") != "deepksoc-model":
        raise ModelFileError(f"{path}: not a deepksoc model file")
    if blob.get("format_version") != MODEL_FORMAT_VERSION:
        raise ModelFileError(
            f"{path}: model format version {blob.get('format_version')!r}, this deepksoc reads "
            f"{MODEL_FORMAT_VERSION}; refit the model"
        )
    kind = blob.get("kind")
    if kind not in MODEL_KINDS:
        raise ModelFileError(f"{path}: unknown model kind {kind!r}; known: {sorted(MODEL_KINDS)}")
    if _tensor_digest(blob["state"]) != blob.get("sha256"):
        raise ModelFileError(f"{path}: checksum mismatch: the model file is corrupted")
    model = MODEL_KINDS[kind](**blob["hparams"])
    try:
        model.load_state_dict(blob["state"])
    except RuntimeError as exc:
        raise ModelFileError(f"{path}: parameters do not fit a {kind} model: {exc}") from exc
    model.meta = blob.get("meta", {})
    return model


def load_deep(path: str | os.PathLike):
    """The deep model of a training checkpoint; a model of another kind is refused by name."""
    model = load_model(path)
    if model.kind != "deep":
        raise ModelFileError(f"{path}: a {model.kind} model, not a deep one; pass the best.ckpt "
                             f"of a python -m deepksoc.train run")
    return model


# the hyper-parameters of a KoopmanModule checkpoint that rebuild its DeepKoopman
DEEP_HPARAMS = ("state_dim", "input_dim", "latent_dim", "width", "depth", "activation",
                "constant", "eta_mean", "eta_std")


def load_checkpoint(path: str | os.PathLike):
    """The :class:`DeepKoopman` of a training checkpoint (``weights_only``), rebuilt from its
    primitive hyper-parameters and its ``model.`` weights: reading a model needs no Lightning."""
    path = Path(path)
    blob = safe_torch_load(path, "checkpoint")
    if not isinstance(blob, dict) or "state_dict" not in blob:
        raise ModelFileError(f"{path}: not a Lightning checkpoint (no state_dict)")
    hp = blob.get("hyper_parameters", {})
    missing = [k for k in DEEP_HPARAMS if k not in hp]
    if missing:
        raise ModelFileError(f"{path}: checkpoint of another model class (hyper-parameters lack "
                             f"{missing}); deepksoc reads KoopmanModule checkpoints")
    state = {k.removeprefix("model."): v for k, v in blob["state_dict"].items()
             if k.startswith("model.")}
    try:
        model = DeepKoopman(hp["state_dim"], hp["input_dim"],
                            **{k: hp[k] for k in DEEP_HPARAMS[2:]},
                            bilinear=bool(hp.get("bilinear", False)))  # (older: linear)
        model.load_state_dict(state)
    except (RuntimeError, TypeError, KeyError, ValueError) as exc:
        raise ModelFileError(f"{path}: does not rebuild a KoopmanModule: {exc}") from exc
    model.eval()
    model.meta = {"checkpoint": str(path), "system": hp.get("system"), "filter": hp.get("filter"),
                  "dataset": hp.get("dataset")}
    return model


def recorded_system(model) -> dict | None:
    """The system a loaded model was made for (``System.params()`` of its data), if recorded."""
    return model.meta.get("system")


def recorded_filter(model):
    """The filter of a loaded model's data (:func:`deepksoc.filters.from_record`); None for a
    model that records none (fitted in memory, or a file older than the filter records)."""
    record = model.meta.get("filter")
    return None if record is None else filters.from_record(record)


def gain_path_for(model_path: str | os.PathLike) -> Path:
    """Where the design step writes the gain of a model: ``<model stem>.gain.pt`` beside it."""
    p = Path(model_path)
    return p.with_name(p.stem + ".gain.pt")


def save_gain(path, K: torch.Tensor, P: torch.Tensor, report: dict, cost: dict, design: dict,
              model_path, schedule: torch.Tensor | None = None, key: str | None = None) -> Path:
    """Write a gain file: K_Ψ, the Riccati solution P, the design's report, the cost record
    (``Cost.record()``) and the design's settings (``design.discount``, the read-out's), tied to
    the model file by its sha256; ``schedule`` the gains (T, m, N) of a finite-horizon read-out;
    ``key`` the design's cache key (:mod:`deepksoc.pipeline.cache`)."""
    extra = {} if schedule is None else {"schedule": schedule.detach().cpu().double()}
    if key is not None:
        extra["cache_key"] = key
    return atomic_torch_save(
        {
            **extra,
            "format": "deepksoc-gain",
            "format_version": GAIN_FORMAT_VERSION,
            "K": K.detach().cpu().double(),
            "P": P.detach().cpu().double(),
            "report": _plain(report),
            "cost": _plain(cost),
            "design": _plain(design),
            "model_file": str(Path(model_path).name),
            "model_sha256": file_sha256(model_path),
        },
        path,
    )


def load_gain(path, model_path=None) -> dict:
    """A gain file's contents (``cost`` and ``design`` as plain dicts); a version-1 file's
    combined record is split into the two."""
    blob = safe_torch_load(path, "gain")
    if not isinstance(blob, dict) or blob.get("format") != "deepksoc-gain":
        raise ModelFileError(f"{path}: not a deepksoc gain file")
    version = blob.get("format_version")
    if version == 1:
        both = blob.get("design", {})
        blob = {**blob, "cost": {k: both[k] for k in COST_KEYS if k in both},
                "design": {"discount": both.get("discount")}}
    elif version != GAIN_FORMAT_VERSION:
        raise ModelFileError(f"{path}: gain format version {version!r} is not "
                             f"{GAIN_FORMAT_VERSION}; rerun the design step")
    if model_path is not None and file_sha256(model_path) != blob.get("model_sha256"):
        raise ModelFileError(
            f"{path}: this gain was designed for another model than {model_path} (sha256 "
            f"differs); rerun the design step on it"
        )
    return blob


def _plain(obj):
    """Reports as plain Python (weights_only loading accepts only primitives and tensors)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    if isinstance(obj, torch.Tensor):
        return obj.tolist()
    return float(obj) if hasattr(obj, "__float__") else str(obj)
