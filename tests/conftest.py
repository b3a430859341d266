import os

import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("lunarhda", deadline=None, max_examples=25, derandomize=True)
settings.load_profile("lunarhda")

NO_JIT = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")


@pytest.fixture
def flat_dem():
    from lunarhda.terrain import Dem

    return Dem(np.full((40, 40), 2.0), 0.5)


@pytest.fixture(scope="session")
def autzen_designated(tmp_path_factory):
    """``lunarhda designate`` of the Autzen LAZ at 1 m, no figures: one run shared by the
    tests that read its outputs (test_geo, test_readers)."""
    from lunarhda.cli import main

    laz = os.path.join(os.path.dirname(__file__), "..", "data", "earth", "autzen_trim.laz")
    out = tmp_path_factory.mktemp("autzen") / "o"
    assert main(["designate", laz, "--out", str(out), "--gsd", "1.0", "--no-figures"]) == 0
    return out
