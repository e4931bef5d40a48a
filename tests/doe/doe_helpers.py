"""Paths shared by the tests of demcal.doe (imported as `from doe_helpers import ...`, like every
test folder's helpers: conftest.py holds fixtures only)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
