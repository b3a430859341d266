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
