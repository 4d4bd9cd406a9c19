"""What every command line shares: the structured schemas registered once, before Hydra composes
(:func:`deepksoc.schemas.register`); a typed error ends the run with one clear block on stderr
and exit status 2 (no traceback unless ``HYDRA_FULL_ERROR=1`` or ``DEEPKSOC_VERBOSE=1``),
and the libraries' chatter is kept off a run's output.

Hydra reports its own composition errors (a mistyped key, an ill-typed value) in a few lines
without a traceback and exits with 1; :func:`run` turns that into 2 as well. An unexpected
exception keeps Hydra's report with its traceback and status 1.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
import warnings
from pathlib import Path

from deepksoc import overrides, schemas
from deepksoc.errors import DeepKSOCError

USAGE_ERROR = 2
_task_started = False


def verbose() -> bool:
    return any(os.environ.get(k, "") not in ("", "0") for k in ("HYDRA_FULL_ERROR", "DEEPKSOC_VERBOSE"))


def quiet_libraries() -> None:
    """Lightning's advertising tips and a deprecation warning it triggers itself say nothing
    about the run; they are dropped (every other warning and log line stays)."""
    warnings.filterwarnings("ignore", message=r".*LeafSpec.*is deprecated")

    class _NoTips(logging.Filter):
        def filter(self, record: logging.LogRecord) -> bool:
            return "Tip:" not in record.getMessage()

    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        log = logging.getLogger(name)
        if not any(type(f).__name__ == "_NoTips" for f in log.filters):  # once, even in a sweep
            log.addFilter(_NoTips())


def task(command: str):
    """Decorate a Hydra task function (under ``@hydra.main``): typed errors end the run cleanly."""

    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(cfg):
            global _task_started
            _task_started = True
            quiet_libraries()
            try:
                return fn(cfg)
            except DeepKSOCError as exc:
                if verbose():
                    raise
                print(f"python -m {command}: {type(exc).__name__}: {exc}\n"
                      f"(set HYDRA_FULL_ERROR=1 for the traceback)", file=sys.stderr)
                sys.exit(USAGE_ERROR)

        return wrapper

    return decorate


def run_dir() -> Path:
    """The running Hydra job's output folder (where a step writes when no folder is given)."""
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


def run(hydra_main, config_name: str) -> None:
    """Run a ``@hydra.main`` function of ``conf/<config_name>.yaml``. Its overrides are checked
    first (:func:`deepksoc.overrides.check`: a key the schema lacks, with or without ``+``, or a
    group option with no file, exits with status 2 naming it), the folder of added configs is
    put on Hydra's search path, and a configuration Hydra refused before the task started
    exits with status 2, like a typed error inside it."""
    global _task_started
    _task_started = False  # a process may run several (the tests run them in-process)
    argv = sys.argv[1:]
    try:
        overrides.check(config_name, [a for a in argv if "=" in a and not a.startswith("-")],
                        _config_dir_flags(argv))
        sys.argv = [sys.argv[0], *overrides.with_searchpath(argv)]
    except DeepKSOCError as exc:
        if verbose():
            raise
        print(f"python -m deepksoc.{config_name}: {type(exc).__name__}: {exc}", file=sys.stderr)
        raise SystemExit(USAGE_ERROR) from None
    try:
        hydra_main()
    except SystemExit as exc:
        if exc.code == 1 and not _task_started:
            raise SystemExit(USAGE_ERROR) from None
        raise


def _config_dir_flags(argv) -> list[str]:
    """The folders of ``--config-dir DIR`` / ``-cd DIR`` / ``--config-dir=DIR`` in ``argv``."""
    out = []
    for i, arg in enumerate(argv):
        if arg in ("--config-dir", "-cd") and i + 1 < len(argv):
            out.append(argv[i + 1])
        elif arg.startswith("--config-dir="):
            out.append(arg.partition("=")[2])
    return out


schemas.register()  # before any @hydra.main of the entry points composes
