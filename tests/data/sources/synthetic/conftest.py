import pytest
from synthetic_geometry import sample_clips


@pytest.fixture(scope="module")
def clips():
    """The shared sample of synthetic clips (``synthetic_geometry.sample_clips``)."""
    return sample_clips()
