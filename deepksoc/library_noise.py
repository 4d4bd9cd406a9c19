"""Lines the libraries print that say nothing about a run, dropped wherever deepksoc trains
(the command lines, and the pipeline's training and search when called from Python or a
script): Lightning's advertising tips, the accelerators it did not use, the seed it set (the
run's config holds it), its "`Trainer.fit` stopped" (deepksoc logs where a run ended and its
best checkpoint), and a deprecation warning Lightning triggers itself. Every other
warning and log line stays.
"""

from __future__ import annotations

import logging
import warnings

# a tip is matched anywhere in its line; the others at its start
TIP = "Tip:"
LINE_STARTS = ("GPU available:", "TPU available:", "HPU available:", "Seed set to",
               "`Trainer.fit` stopped")  # the run's own log says where it ended
LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero",
           "lightning.fabric.utilities.seed")


class _Noise(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return TIP not in message and not message.startswith(LINE_STARTS)


def quiet() -> None:
    """Install the filters (once per process: a sweep's jobs call it again)."""
    warnings.filterwarnings("ignore", message=r".*LeafSpec.*is deprecated")
    for name in LOGGERS:
        log = logging.getLogger(name)
        if not any(isinstance(f, _Noise) for f in log.filters):
            log.addFilter(_Noise())
