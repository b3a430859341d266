"""A probability quoted against a threshold stays on its side of it (``designation.p_text``):
a refusal must never read "no site reaches P(safe) 0.95; the best has P(safe) 0.95"."""
from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from lunarhda.designation import p_text


def test_hand_values():
    assert p_text(0.94973, 0.95) == "0.9497"
    assert p_text(0.949999, 0.95) == "0.949999"
    assert p_text(0.95, 0.95) == "0.95"
    assert p_text(0.9712) == "0.97"
    assert p_text(0.2, 0.95) == "0.20"
    assert p_text(float("nan"), 0.95) == "nan"


@given(st.floats(0.0, 1.0), st.floats(0.01, 0.999))
def test_the_text_is_on_the_same_side_of_the_threshold(p, thr):
    t = p_text(p, thr)
    assert (float(t) < thr) == (p < thr) or abs(p - thr) < 1e-8
    assert float(t) == np.round(p, len(t.split(".")[1])) or len(t) > 9
