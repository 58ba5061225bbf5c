import numpy as np
import pytest

from polyformation.model.ring import Ring


def chains_ring(sizes, min_vertices=1):
    """A ring whose chains have the given sizes, in order, anchor at robot 0."""
    return Ring.from_chain_sizes(sizes, min_vertices=min_vertices)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
