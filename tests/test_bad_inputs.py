"""Every case of the bad-input catalogue (tests/bad_inputs.py) raises its typed error with a
message naming the bad thing; docs/errors.md lists exactly these cases."""

import re
from pathlib import Path

import pytest
from bad_inputs import CASES, CLIExit, Workspace, message_of

from deepksoc.errors import DeepKSOCError

DOC = Path(__file__).resolve().parents[1] / "docs" / "errors.md"


@pytest.fixture(scope="module")
def ws(tmp_path_factory):
    return Workspace(tmp_path_factory.mktemp("bad-inputs"))


# the command-line cases and those of the Lightning entry points (a Trainer and its data built
# for each) are slow: make test-fast leaves them out, make test runs every case
SLOW_ENTRIES = ("train", "search", "demo")


@pytest.mark.parametrize("case", [
    pytest.param(c, marks=[pytest.mark.slow] if c.error is CLIExit or c.entry in SLOW_ENTRIES
                 else []) for c in CASES
], ids=[f"{c.entry}: {c.wrong}" for c in CASES])
def test_bad_input_is_refused_with_a_typed_error_naming_it(case, ws):
    assert issubclass(case.error, DeepKSOCError) or case.error is CLIExit
    message = message_of(case, ws)
    assert re.search(case.match, message), f"{case.entry}: {case.wrong}: {message!r}"


def test_the_catalogue_in_docs_lists_exactly_these_cases():
    rows = [line.split("|")[1:-1] for line in DOC.read_text().splitlines()
            if re.match(r"\| \d+ \|", line)]
    documented = [tuple(c.strip().strip("`") for c in row[1:4]) for row in rows]
    expected = [(c.entry, c.wrong, c.error.__name__) for c in CASES]
    assert documented == expected, "docs/errors.md is stale: run python tests/error_catalogue.py"
    assert f"{len(CASES)} cases" in DOC.read_text()


def test_cases_are_distinct():
    keys = [(c.entry, c.wrong) for c in CASES]
    assert len(keys) == len(set(keys))
