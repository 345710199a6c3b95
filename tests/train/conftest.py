import pytest
import torch

from tests.train.helpers import make_scene


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Training tests run single-threaded: tiny tensors gain nothing from more
    threads, and on a shared machine OpenMP's spinning barriers slow them down
    many times over."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A synthetic scene of 4 frames per sequence (8 training frames), built once per
    module; a module that needs another scene defines its own ``scene``."""
    root = tmp_path_factory.mktemp("scene")
    make_scene(root, frames=4)
    return root
