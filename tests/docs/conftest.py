"""tests/docs: print which docs examples ran and which did not (slow, skip, pending) at the end."""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
import doc_examples  # noqa: E402


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than ~20 s on one core (still run in CI)")


def pytest_terminal_summary(terminalreporter):
    lines = doc_examples.summary_lines()
    if lines:
        terminalreporter.section("docs examples")
        for line in lines:
            terminalreporter.write_line(line)
