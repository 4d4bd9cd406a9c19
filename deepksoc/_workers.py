"""Named jobs in processes of their own, side by side: a step's independent parts on the cores
it has (the benchmark's filters).

Each job runs in a spawned process (no state of this one inherited but what its arguments
carry). It talks to this process through a pipe of its own: its log records, handled here by
the loggers of their names (the console, a run's log file), each message prefixed by the job's
name; then its result, or its exception with the job's traceback added as a note. A job whose
process ends without either (killed, out of memory) is a :class:`~deepksoc.errors.WorkerError`
naming it and how it ended; a job whose parent is gone ends at its next log record. On the
first failure, or an interrupt here, the other jobs' processes are stopped before the error is
raised: nothing runs on after the step has failed.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import pickle
import signal
import traceback
from collections.abc import Callable, Mapping
from multiprocessing.connection import Connection, wait
from typing import Any

from deepksoc.errors import WorkerError

STOP_WAIT_S = 10.0  # a stopped job's process is killed if it has not ended by then


def run(jobs: Mapping[str, tuple[Callable, tuple]], workers: int, *, what: str) -> dict[str, Any]:
    """{name: target(*args)} of ``jobs`` ({name: (target, args)}: a module-level function and
    picklable arguments), at most ``workers`` processes at a time, started in the order given;
    ``what`` names the step in errors ("the benchmark")."""
    context = multiprocessing.get_context("spawn")
    levels = _levels()
    pending, running, results = list(jobs), {}, {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                name = pending.pop(0)
                receive, send = context.Pipe(duplex=False)
                target, args = jobs[name]
                process = context.Process(target=_job, args=(send, name, levels, target, args),
                                          name=f"deepksoc {name}")
                process.start()
                send.close()  # the job's end: EOF here once its process is gone
                running[name] = (process, receive)
            ready = set(wait([c for _, c in running.values()]))
            for name, (process, receive) in list(running.items()):
                if receive not in ready:
                    continue
                finished, value = _read(receive, name, what, process)
                if finished:
                    process.join()
                    del running[name]
                    results[name] = value
    finally:
        _stop(running.values())
    return {name: results[name] for name in jobs}


def _read(receive: Connection, name: str, what: str, process) -> tuple[bool, Any]:
    """(True, the result) once the job's result has come, (False, None) after a log record;
    its exception raised, or a :class:`WorkerError` where its process ended without a word."""
    try:
        kind, *body = receive.recv()
    except (EOFError, OSError, pickle.UnpicklingError):
        process.join(STOP_WAIT_S)
        raise WorkerError(f"{what}: the job {name!r} ended without finishing "
                          f"({_ending(process.exitcode)}); what it finished is kept") from None
    if kind == "log":
        record = body[0]
        logging.getLogger(record.name).handle(record)
        return False, None
    if kind == "done":
        return True, body[0]
    error, text = body
    error.add_note(f"(raised in {what}'s job {name!r}; its traceback:)\n{text.rstrip()}")
    raise error


def _ending(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _stop(running) -> None:
    for process, _ in running:
        if process.is_alive():
            process.terminate()
    for process, receive in running:
        process.join(STOP_WAIT_S)
        if process.is_alive():
            process.kill()
            process.join()
        receive.close()


def _levels() -> dict[str, int]:
    """The root logger's level and every logger's own, for a job to log at the same levels."""
    levels = {"": logging.getLogger().level}
    for name, logger in logging.root.manager.loggerDict.items():
        if isinstance(logger, logging.Logger) and logger.level != logging.NOTSET:
            levels[name] = logger.level
    return levels


class _ToParent(logging.Handler):
    """A job's log records, their messages formatted and prefixed by the job's name, sent up
    its pipe (one sender at a time, under the handler's lock: a job may log from several
    threads, and its result goes up the same pipe)."""

    def __init__(self, pipe: Connection, label: str):
        super().__init__()
        self.pipe, self.label = pipe, label

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = record.getMessage()
            if record.exc_info:
                message += "\n" + "".join(traceback.format_exception(*record.exc_info))
            record = logging.makeLogRecord({**record.__dict__, "msg": f"[{self.label}] {message}",
                                            "args": None, "exc_info": None, "exc_text": None})
            payload = pickle.dumps(("log", record))
        except Exception:  # a record that cannot be sent must not end the job
            self.handleError(record)
            return
        try:
            self.pipe.send_bytes(payload)  # Handler.handle holds the lock around emit
        except OSError:  # the parent is gone (killed): nobody to work for, nothing to report to
            os._exit(1)


def _job(send: Connection, name: str, levels: dict, target: Callable, args: tuple) -> None:
    handler = _ToParent(send, name)
    root = logging.getLogger()
    root.handlers[:] = [handler]
    for logger, level in levels.items():
        logging.getLogger(logger or None).setLevel(level)
    try:
        message = pickle.dumps(("done", target(*args)))
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
        message = pickle.dumps(("error", _picklable(exc), traceback.format_exc()))
    with handler.lock:
        send.send_bytes(message)
    send.close()


def _picklable(exc: BaseException) -> BaseException:
    """``exc`` where it survives pickling (its type kept for the caller's handlers), else a
    :class:`WorkerError` with its type and message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return WorkerError(f"{type(exc).__name__}: {exc}")
