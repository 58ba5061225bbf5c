import os

# crazyflow needs SciPy's array API mode, which must be set before anything imports SciPy (as
# pandas, dask and matplotlib's users in this session do); a `polyform fly` process imports
# crazyflow before SciPy and needs nothing.
os.environ.setdefault("SCIPY_ARRAY_API", "1")

import numpy as np
import pytest

from polyformation.model.ring import Ring


def chains_ring(sizes, min_vertices=1):
    """A ring whose chains have the given sizes, in order, anchor at robot 0."""
    return Ring.from_chain_sizes(sizes, min_vertices=min_vertices)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
