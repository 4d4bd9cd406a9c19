"""Datasets on disk: the CE-mode trajectories every lifted model is fitted to, and their recipes."""

from deepksoc.data.format import FORMAT_VERSION, Dataset, load, save
from deepksoc.data.recipes import default_path, generate, regenerate

__all__ = ["Dataset", "load", "save", "FORMAT_VERSION", "generate", "regenerate", "default_path"]
