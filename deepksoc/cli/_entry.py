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
import inspect
import logging
import os
import re
import shutil
import sys
import warnings
from pathlib import Path

from omegaconf import OmegaConf, open_dict

from deepksoc import _lock, config, library_noise, overrides, schemas
from deepksoc.errors import DeepKSOCError
from deepksoc.pipeline import compose

USAGE_ERROR = 2
INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a job Ctrl-C ended
_task_started = False


def verbose() -> bool:
    return any(os.environ.get(k, "") not in ("", "0") for k in ("HYDRA_FULL_ERROR", "DEEPKSOC_VERBOSE"))


def invoked(module: str) -> str:
    """The command as it was run: the console script's name (``deepksoc-evaluate``) where it
    was one, else ``python -m <module>``."""
    script = Path(sys.argv[0]).name if sys.argv and sys.argv[0] else ""
    return script if script.startswith("deepksoc-") else f"python -m {module}"


def config_path(module: str) -> str:
    """The config folder for a command's ``@hydra.main`` (:func:`deepksoc.config.config_dir`);
    a ``$DEEPKSOC_CONFIG_DIR`` that cannot be used ends the command with one block and exit 2
    as it is imported, not with a traceback."""
    try:
        return str(config.config_dir())
    except DeepKSOCError as exc:
        if verbose():
            raise
        print(f"{invoked(module)}: {type(exc).__name__}: {exc}", file=sys.stderr)
        raise SystemExit(USAGE_ERROR) from None


def task(command: str, *, interrupted: str):
    """Decorate a Hydra task function (under ``@hydra.main``): typed errors end the run cleanly,
    and so does Ctrl-C: one line saying what was kept and how to go on (``interrupted``, with
    ``{run_dir}`` the run's folder), exit status 130."""

    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(cfg):
            global _task_started
            _task_started = True
            library_noise.quiet()
            made = _new_run_folder()
            try:
                schemas.check_ranges(cfg)
                with warnings.catch_warnings():  # the command's warnings, one line each
                    warnings.showwarning = _one_line
                    return fn(cfg)
            except DeepKSOCError as exc:
                if verbose():
                    raise
                print(f"{invoked(command)}: {type(exc).__name__}: {exc}\n"
                      f"(set HYDRA_FULL_ERROR=1 for the traceback)", file=sys.stderr)
                _drop_refused_run_folder(made)
                sys.exit(USAGE_ERROR)
            except KeyboardInterrupt:
                if verbose():
                    raise
                print(f"\n{invoked(command)}: interrupted; "
                      f"{interrupted.format(run_dir=run_dir(), out_dir=cfg.get('out_dir'))}",
                      file=sys.stderr)
                sys.exit(INTERRUPTED)

        return wrapper

    return decorate


def _one_line(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning on the command line: its kind and message (no source line of ours)."""
    print(f"{category.__name__}: {message}", file=file or sys.stderr)


def _new_run_folder() -> Path | None:
    """The run's folder if this run made it: in a single run (a sweep's job keeps its folder,
    which the sweep's summary names), holding only Hydra's record and an empty log (a folder
    that held an earlier run has that run's log)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hydra = HydraConfig.get()
    if hydra.mode != RunMode.RUN:
        return None
    folder = Path(hydra.runtime.output_dir)
    log_file = folder / f"{hydra.job.name}.log"
    if not _only_record(folder):
        return None
    return folder if not log_file.is_file() or log_file.stat().st_size == 0 else None


def _only_record(folder: Path) -> bool:
    """Whether ``folder`` holds nothing but Hydra's record of the run and its log."""
    from hydra.core.hydra_config import HydraConfig

    hydra = HydraConfig.get()
    record = {f"{hydra.job.name}.log", *([hydra.output_subdir] if hydra.output_subdir else [])}
    return folder.is_dir() and {p.name for p in folder.iterdir()} <= record


def _drop_refused_run_folder(folder: Path | None) -> None:
    """A refused run leaves no folder of its own holding only Hydra's record and its log; one
    the run wrote into before it failed (an out_dir inside it: a benchmark's finished
    evaluations) is kept."""
    if folder is not None and _only_record(folder):
        for handler in list(logging.getLogger().handlers):  # its log file's, closed first
            if Path(getattr(handler, "baseFilename", "/")).parent == folder:
                handler.close()
                logging.getLogger().removeHandler(handler)
        shutil.rmtree(folder, ignore_errors=True)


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
    if "--help" in argv or "-h" in argv:
        print_help(config_name, sys.modules[hydra_main.__module__].__doc__ or "",
                   [a for a in argv if a not in ("--help", "-h")])
        return
    try:
        overrides.check(config_name, [a for a in argv if "=" in a and not a.startswith("-")],
                        _config_dir_flags(argv))
        for arg in argv:  # refused before Hydra writes its record of this run into that folder
            if arg.startswith("hydra.run.dir="):
                _lock.refuse_if_held(arg.partition("=")[2], config_name)
        sys.argv = [sys.argv[0], *overrides.with_searchpath(argv)]
    except DeepKSOCError as exc:
        if verbose():
            raise
        print(f"{invoked('deepksoc.' + config_name)}: {type(exc).__name__}: {exc}",
              file=sys.stderr)
        raise SystemExit(USAGE_ERROR) from None
    try:
        hydra_main()
    except SystemExit as exc:
        if exc.code == 1 and not _task_started:
            raise SystemExit(USAGE_ERROR) from None
        raise


def print_help(config_name: str, doc: str, overrides) -> None:
    """``--help``: the command's purpose, each config group with its options and the one
    chosen, and the composed config. Hydra's own ``--help`` lists the groups by composing the
    config once per group (2–3 s here); this reads the group folders instead.
    ``--hydra-help`` still prints Hydra's flags."""
    try:
        cfg = compose(config_name, overrides, with_hydra=True)
    except DeepKSOCError as exc:
        print(f"{invoked('deepksoc.' + config_name)}: {type(exc).__name__}: {exc}",
              file=sys.stderr)
        raise SystemExit(USAGE_ERROR) from None
    choices = {k: v for k, v in cfg.hydra.runtime.choices.items() if not k.startswith("hydra")}
    lines = [f"python -m deepksoc.{config_name} [KEY=VALUE ...] [GROUP=OPTION ...] "
             f"[-m for a sweep]", "", _plain(inspect.cleandoc(doc)), "", "Config groups (GROUP=OPTION; "
             "the chosen one in brackets):"]
    for group, chosen in sorted(choices.items()):
        options = config.group_options(group.partition("@")[0])
        shown = ", ".join(f"[{o}]" if o == chosen else o for o in options)
        lines.append(f"  {group}: {shown}" + ("   (null: read from the input file)"
                                              if chosen is None and group == "system" else ""))
    with open_dict(cfg):
        del cfg["hydra"]
    lines += ["", f"The config (conf/{config_name}.yaml with the overrides given; every key can "
              f"be overridden as KEY=VALUE):", "", OmegaConf.to_yaml(cfg).rstrip(), "",
              "Hydra's own flags (--cfg, --multirun, --config-dir, ...): --hydra-help. "
              "Every setting: docs/configuration.md; every error: docs/errors.md."]
    print("\n".join(lines))


def _plain(doc: str) -> str:
    """A docstring's reST roles and literals as plain text (``x`` and :func:`x` as x)."""
    return re.sub(r"(?::\w+:)?`{1,2}([^`]+)`{1,2}", r"\1", doc)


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
