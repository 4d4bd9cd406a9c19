"""Direct policy search: the best belief-feedback controller of a class, the ceiling of every
comparison.

A policy u = π(η) (:mod:`deepksoc.policies.searched`: affine in η, or affine plus an MLP) is
trained by backpropagation through the batched closed loop (:mod:`deepksoc.search.loop`: the
true plant, the chosen filter on sampled measurements) to minimise the realised cost, as a
LightningModule (:mod:`deepksoc.search.module`, imported where training happens: reading a
searched policy needs no Lightning). ``python -m deepksoc.search`` (Hydra,
:mod:`deepksoc.cli.search`) writes checkpoints that :func:`deepksoc.policies.load` turns into a
policy like any other.
"""

from deepksoc.search.loop import validation_cost

__all__ = ["validation_cost"]
