"""Shared pytest plumbing: only the reliability summary (tests/test_reliability*.py) lives here.

The reliability tests record, through the ``reliability`` fixture, every bad input they feed
the toolkit, every fault they inject (kills, damaged files), every other property they check
(determinism, no network, ...) and every id a batch had to deliver;
``pytest_terminal_summary`` prints the totals at the end of every run (the README quotes them).
"""
from __future__ import annotations

from collections import Counter
from contextlib import contextmanager

import pytest


class ReliabilityLog:
    """Counts for the summary. A check counts as handled / survived only when the ``with``
    block around it finishes without an exception (its assertions passed)."""

    def __init__(self):
        self.inputs: dict = {}     # (case, route) -> handled
        self.faults: list = []     # [kind, survived]
        self.checks: list = []     # [kind, passed]
        self.expected = 0          # ids that some output had to contain
        self.lost: set = set()     # (where, id) missing from an output

    @contextmanager
    def input(self, case: str, route: str):
        """A bad or odd input ``case`` fed through ``route`` (library, match, label, ...)."""
        self.inputs[(case, route)] = False
        yield
        self.inputs[(case, route)] = True

    @contextmanager
    def check(self, kind: str):
        """Any other property checked (determinism, no network, nothing outside --out)."""
        entry = [kind, False]
        self.checks.append(entry)
        yield
        entry[1] = True

    @contextmanager
    def fault(self, kind: str):
        """An injected fault of ``kind`` (SIGKILL, truncated shard, ...) and its recovery."""
        entry = [kind, False]
        self.faults.append(entry)
        yield
        entry[1] = True

    def items(self, where: str, expected, got) -> None:
        """Ids ``expected`` in an output and the ids it really holds (``got``)."""
        expected, got = set(expected), set(got)
        self.expected += len(expected)
        self.lost |= {(where, i) for i in expected - got}

    def lines(self) -> list[str]:
        if not (self.inputs or self.faults or self.checks or self.expected):
            return ["no reliability tests ran (tests/test_reliability*.py)"]

        def detail(kinds):
            counts = Counter(kinds)
            return f" ({', '.join(f'{k} {n}' for k, n in sorted(counts.items()))})" if counts else ""

        cases = {c for c, _ in self.inputs}
        inputs = (f"inputs tried: {len(cases)} bad or odd inputs, {len(self.inputs)} runs through "
                  f"the toolkit{detail(r for _, r in self.inputs)}; handled "
                  f"{sum(self.inputs.values())}/{len(self.inputs)}")
        faults = (f"faults survived: {sum(ok for _, ok in self.faults)}/{len(self.faults)}"
                  f"{detail(k for k, _ in self.faults)}")
        checks = (f"other checks passed: {sum(ok for _, ok in self.checks)}/{len(self.checks)}"
                  f"{detail(k for k, _ in self.checks)}")
        lost = f"items lost: {len(self.lost)} of {self.expected} expected in outputs"
        return [inputs, faults, checks, lost] + [f"  lost: {i} ({w})" for w, i in sorted(self.lost)]


_LOG = ReliabilityLog()


@pytest.fixture
def reliability() -> ReliabilityLog:
    """The session's reliability counters (one object shared by every test)."""
    return _LOG


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    terminalreporter.section("reliability summary")
    for line in _LOG.lines():
        terminalreporter.write_line(line)
