"""The PyG patch reaches spawned DataLoader workers (the default start method on
macOS and Windows): through ``worker_init_fn=pyg_backend_worker_init``, and through
the environment variable that ``use_as_pyg_backend`` sets for child processes."""
import os

import pytest
import torch
import torch_geometric.typing as pyg_typing
from torch_geometric.data import Data, Dataset
from torch_geometric.loader import DataLoader
from torch_geometric.transforms import KNNGraph

from org_pyg.nn import pyg_backend_worker_init, restore_pyg_backend, use_as_pyg_backend
from org_pyg.nn.pyg_backend import ENV_VAR

# each test starts a fresh interpreter that imports torch_geometric: seconds apiece
pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    bool(pyg_typing.WITH_KNN),
    reason="pyg-lib provides knn here: a worker needs no patch, so none of this applies")]


class Points(Dataset):
    """Two point clouds of 6 points; KNNGraph(k=2) runs in the worker."""

    def __init__(self):
        super().__init__(transform=KNNGraph(k=2))

    def len(self):
        return 2

    def get(self, idx):
        return Data(pos=torch.arange(18.0).view(6, 3) * (idx + 1))


def _edges(**loader_kwargs):
    loader = DataLoader(Points(), batch_size=2, num_workers=1,
                        multiprocessing_context="spawn", **loader_kwargs)
    (batch,) = list(loader)
    return batch.edge_index


@pytest.fixture(autouse=True)
def _unpatched():
    restore_pyg_backend()
    assert ENV_VAR not in os.environ
    yield
    restore_pyg_backend()
    assert ENV_VAR not in os.environ


def test_worker_init_fn_patches_a_spawned_worker():
    edges = _edges(worker_init_fn=pyg_backend_worker_init)
    assert edges.shape == (2, 24)  # 12 points, 2 neighbours each
    # points on a line: the nearest of point 2 are 1 and 3
    assert sorted(edges[0, edges[1] == 2].tolist()) == [1, 3]


def test_the_context_manager_reaches_a_spawned_worker():
    with use_as_pyg_backend():
        assert os.environ[ENV_VAR] == "1"
        edges = _edges()
    assert edges.shape == (2, 24)
    assert ENV_VAR not in os.environ  # unset again with the patch
