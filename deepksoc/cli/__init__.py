"""Hydra entry points: thin wrappers over plain functions that tests call directly."""
