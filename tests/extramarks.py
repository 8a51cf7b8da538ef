"""``needs_extra(module)``: skip a test where the install lacks an extra's
module, with the line that says which ``pip install`` brings it (the one
:func:`flightcore.extras.install_hint` writes). For tests that go through a
CLI's ``main``, which turns the missing extra into an exit status; a test
that calls the library itself needs no mark (tests/conftest.py skips on the
MissingExtraError it raises)."""
from __future__ import annotations

import importlib.util

import pytest

from flightcore.extras import install_hint


def needs_extra(module: str):
    return pytest.mark.skipif(importlib.util.find_spec(module) is None, reason=install_hint(module))
