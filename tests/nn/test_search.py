"""kNN and radius share one core: the same checks give the same messages, and
`auto` follows one policy (the tree where it pays, else the dense search; never an
optional package)."""
import pytest
import torch

from org_pyg import _optional
from org_pyg.nn import knn, knn_graph, radius, radius_graph, search
from org_pyg.nn.knn import _resolve_backend as knn_backend
from org_pyg.nn.radius import _resolve_backend as radius_backend

X = torch.rand(4, 2)
B = torch.tensor([0, 0, 1, 1])


def message(call):
    with pytest.raises((ValueError, ImportError)) as e:
        call()
    return type(e.value), str(e.value)


@pytest.mark.parametrize("knn_call, radius_call", [
    (lambda: knn_graph(X, 1, torch.tensor([1, 0, 0, 1])),
     lambda: radius_graph(X, 0.5, torch.tensor([1, 0, 0, 1]))),
    (lambda: knn_graph(X, 1, B[:3]), lambda: radius_graph(X, 0.5, B[:3])),
    (lambda: knn_graph(X, 1, B.float()), lambda: radius_graph(X, 0.5, B.float())),
    (lambda: knn_graph(X, 1, B, batch_size=1), lambda: radius_graph(X, 0.5, B, batch_size=1)),
    (lambda: knn_graph(X, 1, B, batch_size=-1), lambda: radius_graph(X, 0.5, B, batch_size=-1)),
    (lambda: knn_graph(X.bool(), 1), lambda: radius_graph(X.bool(), 0.5)),
    (lambda: knn_graph(X, 1, num_workers=0), lambda: radius_graph(X, 0.5, num_workers=0)),
    (lambda: knn_graph(X, 1, flow="up"), lambda: radius_graph(X, 0.5, flow="up")),
    (lambda: knn(X, torch.rand(3, 3), 1), lambda: radius(X, torch.rand(3, 3), 0.5)),
    (lambda: knn(X, X, 1, B, B[:2]), lambda: radius(X, X, 0.5, B, B[:2])),
])
def test_the_same_check_gives_the_same_message(knn_call, radius_call):
    assert message(knn_call) == message(radius_call)


def test_an_absent_optional_backend_is_the_same_error(monkeypatch):
    monkeypatch.setattr(_optional, "WITH_TORCH_CLUSTER", False)
    assert message(lambda: knn_graph(X, 1, backend="torch_cluster")) == \
        message(lambda: radius_graph(X, 0.5, backend="torch_cluster"))
    monkeypatch.setattr(_optional, "scipy_spatial", lambda: None)
    kind, text = message(lambda: knn_graph(X, 1, backend="scipy"))
    assert kind is ImportError and "scipy" in text
    assert (kind, text) == message(lambda: radius_graph(X, 0.5, backend="scipy"))


def test_auto_follows_one_policy(monkeypatch):
    cpu = torch.device("cpu")
    big = torch.zeros(5000, dtype=torch.long)
    assert knn_backend("auto", cpu, 3, False, big) == radius_backend("auto", cpu, 3, 5000) \
        == "scipy"
    assert knn_backend("auto", cpu, 3, False, big[:8]) == radius_backend("auto", cpu, 3, 8) \
        == "torch"
    # without scipy, torch-cluster is not picked in its place: an optional package
    # runs only when named
    monkeypatch.setattr(_optional, "WITH_TORCH_CLUSTER", True)
    monkeypatch.setattr(_optional, "scipy_spatial", lambda: None)
    assert knn_backend("auto", cpu, 3, False, big) == radius_backend("auto", cpu, 3, 5000) \
        == "torch"


def test_scipy_is_probed_in_one_place():
    spatial = _optional.scipy_spatial()
    assert spatial is _optional.scipy_spatial() and hasattr(spatial, "cKDTree")
    assert search.resolve_backend("auto", ("auto", "torch", "scipy"), torch.device("cpu"),
                                  lambda: True) == "scipy"
