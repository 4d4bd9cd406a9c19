"""Jobs in processes of their own (deepksoc._workers): results in the jobs' order, log records
in this process's loggers, a job's exception with its type, a killed job named, the others
stopped on a failure, and a job that outlives its parent ends."""

import logging
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from deepksoc import _workers
from deepksoc.errors import ConfigError, WorkerError


def doubled(x):
    logging.getLogger("deepksoc.test_job").info("doubling %s", x)
    return 2 * x


def refused(x):
    raise ConfigError(f"job.setting: {x} is not a setting")


def killed_after(seconds):
    time.sleep(seconds)
    os.kill(os.getpid(), signal.SIGKILL)


def _say_pid(path):
    with open(f"{path}.part", "w") as fh:
        fh.write(str(os.getpid()))
    os.replace(f"{path}.part", path)


def asleep(path):
    _say_pid(path)
    time.sleep(120)


class Unpicklable(Exception):
    def __reduce__(self):
        raise TypeError("not this one")


def unpicklable():
    raise Unpicklable("made here")


def _gone(pid: int) -> bool:
    """No such process, or one that has ended and waits to be reaped (a zombie)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] in "ZX"
    except FileNotFoundError:
        return True


def test_results_come_back_in_the_jobs_order_with_their_log_records(caplog):
    caplog.set_level(logging.INFO)
    jobs = {name: (doubled, (x,)) for name, x in (("b", 2), ("a", 1), ("c", 3))}
    assert _workers.run(jobs, 2, what="a test") == {"b": 4, "a": 2, "c": 6}
    said = sorted(r.getMessage() for r in caplog.records if r.name == "deepksoc.test_job")
    assert said == ["[a] doubling 1", "[b] doubling 2", "[c] doubling 3"]


def test_a_jobs_error_keeps_its_type_and_the_other_jobs_are_stopped(tmp_path):
    pid_file = tmp_path / "pid"
    started = time.monotonic()
    with pytest.raises(ConfigError, match="job.setting: 7 is not a setting") as raised:
        _workers.run({"sleeper": (asleep, (str(pid_file),)), "bad": (refused, (7,))}, 2,
                     what="a test")
    assert time.monotonic() - started < 60  # not the sleeper's 120 s
    assert any("a test's job 'bad'" in note for note in raised.value.__notes__)
    if pid_file.exists():  # it had started: stopped, not left running
        assert _gone(int(pid_file.read_text()))


def test_a_killed_job_is_named_with_how_it_ended():
    with pytest.raises(WorkerError, match=r"the benchmark: the job 'ukf' ended without finishing "
                                          r"\(killed by SIGKILL\); what it finished is kept"):
        _workers.run({"ekf": (doubled, (1,)), "ukf": (killed_after, (0.2,))}, 2,
                     what="the benchmark")


def test_an_error_that_does_not_pickle_comes_back_as_its_type_and_message():
    with pytest.raises(WorkerError, match="Unpicklable: made here"):
        _workers.run({"one": (unpicklable, ())}, 1, what="a test")


@pytest.mark.slow  # a parent process killed: two interpreters started
def test_a_job_whose_parent_is_killed_ends_at_its_next_log_record(tmp_path):
    """A kill -9 of the step's process leaves its jobs without a parent: a job that logs finds
    its pipe broken and ends (nothing works on for nobody)."""
    pid_file = tmp_path / "pid"
    script = textwrap.dedent(f"""
        import logging, os, sys, time
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from deepksoc import _workers
        from test_workers import chatty
        if __name__ == "__main__":
            logging.basicConfig(level=logging.INFO)
            _workers.run({{"chatty": (chatty, ({str(pid_file)!r},))}}, 1, what="a test")
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not pid_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert pid_file.exists(), "the job never started"
        job = int(pid_file.read_text())
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 20
        while not _gone(job) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _gone(job)
    finally:
        parent.kill()


def chatty(path):
    _say_pid(path)
    while True:
        logging.getLogger("deepksoc.test_job").info("still here")
        time.sleep(0.1)
