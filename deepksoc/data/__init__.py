"""Datasets on disk: the CE-mode trajectories every lifted model is fitted to."""

from deepksoc.data.format import FORMAT_VERSION, Dataset, load, save

__all__ = ["Dataset", "load", "save", "FORMAT_VERSION"]
