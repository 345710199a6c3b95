"""PyG layers for object relation graphs: kNN and radius graphs without pyg-lib (also
as a backend for PyG's own code), the ORG relation layer, a drop-in DynamicEdgeConv,
the detection encoder and the ORG module."""
from .. import _pyg  # noqa: F401  (torch_geometric first, quietly)
from .blocks import LinearBlock
from .config import ORGConfig
from .conv import DynamicEdgeConv, ObjectRelationConv
from .encoder import DetectionEncoder
from .knn import NeighborTable, knn, knn_graph, knn_table
from .org import ObjectRelationGraph
from .pyg_backend import (PyGBackend, PyGBackendRemovedError, pyg_backend_worker_init,
                          use_as_pyg_backend)
from .pyg_backend import restore as restore_pyg_backend
from .radius import radius, radius_graph

__all__ = [
    "knn", "knn_graph", "knn_table", "NeighborTable", "ObjectRelationConv",
    "DynamicEdgeConv", "DetectionEncoder", "ObjectRelationGraph", "ORGConfig", "LinearBlock",
    "radius", "radius_graph", "use_as_pyg_backend", "restore_pyg_backend", "PyGBackend",
    "PyGBackendRemovedError", "pyg_backend_worker_init",
]
