"""Shared pytest plumbing: the skip policy and the reliability summary.

**Skips fail.** ``pip install -e ".[test]"`` installs every optional extra, so a skipped test
means a broken install or a broken test, and the run fails (``unexpected skip``). A developer
without an extra runs ``pytest --allow-skips``: skips are then reported, not failed.

**Reliability summary.** The reliability tests (tests/test_reliability*.py) record, through the
``reliability`` fixture, every bad input they feed the toolkit, every fault they inject
(kills, damaged files), every other property they check (determinism, no network, ...) and
every id a batch had to deliver; ``pytest_terminal_summary`` prints the totals at the end of
every run. README.md quotes them between the ``README_BEGIN`` / ``README_END`` markers: a
run in which every reliability test ran and passed compares that block with what it
printed and fails on any difference (it prints the block to paste), so the README cannot go
stale silently. A partial run (one file, ``-k``, ``-x`` stopping early) skips the comparison
and says so.
"""
from __future__ import annotations

from collections import Counter
from contextlib import contextmanager
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
README_BEGIN = "<!-- reliability summary: printed by pytest (tests/conftest.py); do not edit -->"
README_END = "<!-- end of reliability summary -->"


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

    @staticmethod
    @contextmanager
    def _counted(entries: list, kind: str):
        entry = [kind, False]
        entries.append(entry)
        yield
        entry[1] = True

    def check(self, kind: str):
        """Any other property checked (determinism, no network, nothing outside --out)."""
        return self._counted(self.checks, kind)

    def fault(self, kind: str):
        """An injected fault of ``kind`` (SIGKILL, truncated shard, ...) and its recovery."""
        return self._counted(self.faults, kind)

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


# ------------------------------------------------------------------------------ skips

def pytest_addoption(parser):
    parser.addoption("--allow-skips", action="store_true", default=False,
                     help="report skipped tests instead of failing them (for a development "
                          "install without every extra of [test])")


def _fail_skip(config, rep, what):
    if rep.skipped and not hasattr(rep, "wasxfail") and not config.getoption("allow_skips"):
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = (f"unexpected skip of {what}: {reason}\n"
                        'pip install -e ".[test]" installs every extra, so nothing may skip; '
                        "run pytest --allow-skips to accept skips on a partial install")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail_skip(item.config, outcome.get_result(), item.nodeid)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_skip(collector.config, outcome.get_result(), collector.nodeid)


# ------------------------------------------------------------- reliability summary vs README

_RUN = {"collected": set(), "passed": set(), "deselected": False}


def _is_reliability(nodeid: str) -> bool:
    return Path(nodeid.split("::")[0]).name.startswith("test_reliability")


def pytest_deselected(items):
    if any(_is_reliability(i.nodeid) for i in items):
        _RUN["deselected"] = True


def pytest_collection_finish(session):
    _RUN["collected"] = {i.nodeid for i in session.items if _is_reliability(i.nodeid)}


def pytest_runtest_logreport(report):
    if _is_reliability(report.nodeid) and report.when == "call" and report.passed:
        _RUN["passed"].add(report.nodeid)


def readme_block(text: str) -> list[str]:
    """The lines between README_BEGIN and README_END (inside a code block, indent removed)."""
    lines = text.splitlines()
    start, end = lines.index(README_BEGIN), lines.index(README_END)
    return [ln[4:] if ln.startswith("    ") else ln for ln in lines[start + 1:end] if ln.strip()]


def _readme_verdict():
    """(None | list of problem lines) for this run: None when the run was partial."""
    complete = (_RUN["collected"] and not _RUN["deselected"]
                and _RUN["passed"] == _RUN["collected"])
    if not complete:
        return None
    want = _LOG.lines()
    got = readme_block(README.read_text(encoding="utf-8"))
    if got == want:
        return []
    return ["README.md's reliability block differs from this run's summary; paste this "
            f"between its markers ({README_BEGIN!r}):", ""] + [f"    {ln}" for ln in want]


@pytest.hookimpl(tryfirst=True)
def pytest_sessionfinish(session, exitstatus):
    _RUN["verdict"] = _readme_verdict()
    if _RUN["verdict"] and session.exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    terminalreporter.section("reliability summary")
    for line in _LOG.lines():
        terminalreporter.write_line(line)
    verdict = _RUN.get("verdict")
    if verdict is None:
        terminalreporter.write_line("(README.md's block not compared: not every reliability "
                                    "test ran and passed in this run)")
    elif verdict:
        for line in verdict:
            terminalreporter.write_line(line, red=True)
    else:
        terminalreporter.write_line("README.md's reliability block matches this run")
