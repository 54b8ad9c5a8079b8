import os

import pytest

# Notebooks and long loops shorten themselves under this flag.
os.environ.setdefault("BIACT_TEST_MODE", "1")


@pytest.fixture
def torch_single_thread():
    """Torch on one thread: the machine has two cores, shared with whatever else runs."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
