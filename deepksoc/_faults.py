"""Kill points: where a test may have a step's process killed, deterministically.

``DEEPKSOC_KILL_AT=<point>`` (read once, at import) makes the process SIGKILL itself the first
time it reaches :func:`checkpoint` of that name: ``write:<file name>`` between writing a file's
temporary copy and renaming it into place (:func:`deepksoc._atomic.atomic_write`), and the named
points of the pipeline's steps (``simulate.rollouts``, ``train.epoch<N>``, ``evaluate.loops``, …)
after their work and before their outputs. ``DEEPKSOC_PAUSE_AT=<point>`` stops the process
there instead (SIGSTOP, until a SIGCONT): a run caught mid-work, for the tests of two runs at
once. Unset, a checkpoint is two comparisons.
"""

from __future__ import annotations

import os
import signal

_KILL_AT = os.environ.get("DEEPKSOC_KILL_AT")
_PAUSE_AT = os.environ.get("DEEPKSOC_PAUSE_AT")


def checkpoint(point: str) -> None:
    """SIGKILL this process if ``DEEPKSOC_KILL_AT`` names ``point``; SIGSTOP it if
    ``DEEPKSOC_PAUSE_AT`` does."""
    if _KILL_AT is not None and _KILL_AT == point:
        os.kill(os.getpid(), signal.SIGKILL)
    if _PAUSE_AT is not None and _PAUSE_AT == point:
        os.kill(os.getpid(), signal.SIGSTOP)
