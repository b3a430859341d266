"""Issue 24 (Python user): ``help(run_hda)`` must not open with a 1,000-character signature.

Every public function of ``lunarhda`` (``lunarhda.__all__``) has a short signature: no
configuration object or array is inlined as a default (a default of None is replaced by
the dataclass default inside, and the docstring says so), and the whole
``inspect.signature`` string is under 200 characters. The classes (frozen dataclasses)
list their fields in their constructors by design and are not measured here.
"""
from __future__ import annotations

import inspect

import pytest

import lunarhda

MAX_SIGNATURE = 200

#: stage functions whose inputs alone are long (``unresolved_rocks``: 12 required arrays);
#: they inline no default, and their signature stays under this many characters
MANY_INPUTS = {"unresolved_rocks": 450}

#: simple values a default may be (everything else is an object whose repr would be inlined)
PLAIN = (type(None), bool, int, float, str)


def _public_functions():
    out = []
    for name in lunarhda.__all__:
        obj = getattr(lunarhda, name)
        if inspect.isfunction(obj):
            out.append((name, obj))
    return out


def test_public_functions_are_found():
    names = {n for n, _ in _public_functions()}
    assert {"run_hda", "run_hda_points", "simulate_single_shot", "map_region", "simulate_descent"} <= names


@pytest.mark.parametrize("name,fn", _public_functions(), ids=[n for n, _ in _public_functions()])
def test_signature_is_short(name, fn):
    sig = inspect.signature(fn)
    text = str(sig)
    inlined = [p.name for p in sig.parameters.values()
               if p.default is not inspect.Parameter.empty
               and not (isinstance(p.default, PLAIN)
                        or (isinstance(p.default, tuple) and all(isinstance(v, PLAIN) for v in p.default)))]
    assert not inlined, f"{name}{text}: defaults {inlined} inline an object; use None and document the default"
    assert len(text) < MANY_INPUTS.get(name, MAX_SIGNATURE), f"{name} signature is {len(text)} characters: {text}"


def test_help_of_run_hda_opens_short():
    doc = inspect.signature(lunarhda.run_hda)
    assert "PlaneFitConfig(" not in str(doc) and "HdaConfig(" not in str(doc)
    assert "HdaConfig()" in lunarhda.run_hda.__doc__      # the default is documented


def test_none_means_the_default_config():
    """A None config runs exactly as the dataclass default (same designation, same maps)."""
    import numpy as np

    rng = np.random.default_rng(3)
    z = rng.normal(0.0, 0.02, (40, 40))
    a = lunarhda.run_hda(z, None, rng=1, cell_size_m=0.5)
    b = lunarhda.run_hda(z, lunarhda.HdaConfig(), rng=1, cell_size_m=0.5)
    assert a.config == b.config
    assert (a.designation.row, a.designation.col) == (b.designation.row, b.designation.col)
    np.testing.assert_array_equal(a.maps.integrated, b.maps.integrated)
