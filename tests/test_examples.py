"""Every docstring Example of the package runs (numpydoc ``Examples`` sections, as doctests)."""
from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import lunarhda

MODULES = sorted(m.name for m in pkgutil.walk_packages(lunarhda.__path__, "lunarhda."))


def test_modules_are_found():
    assert {"lunarhda.designation", "lunarhda.report", "lunarhda.core.psafe"} <= set(MODULES)


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name):
    mod = importlib.import_module(name)
    res = doctest.testmod(mod, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert res.failed == 0, f"{name}: {res.failed} of {res.attempted} examples failed"
