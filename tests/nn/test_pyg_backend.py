"""PyG's own kNN / radius code on this package's kernels (org_pyg.nn.use_as_pyg_backend),
each checked against a brute-force reference."""
import logging
import os

import pytest
import torch
import torch_geometric
import torch_geometric.typing as pyg_typing
from torch_geometric.data import Batch, Data
from torch_geometric.nn import DynamicEdgeConv, GravNetConv, XConv
from torch_geometric.nn.unpool import knn_interpolate
from torch_geometric.transforms import KNNGraph, RadiusGraph

from org_pyg.nn import (PyGBackend, PyGBackendRemovedError, pyg_backend_worker_init,
                        restore_pyg_backend, use_as_pyg_backend)
from org_pyg.nn import knn as org_knn
from org_pyg.nn import pyg_backend

from .test_radius import brute_force_radius

# Whether pyg-lib provides the kernels in this installation (then there is nothing to
# patch and the "raises without the call" checks do not apply).
PYG_HAS_KNN = bool(pyg_typing.WITH_KNN)
PYG_HAS_RADIUS = bool(pyg_typing.WITH_RADIUS)
needs_no_pyg_lib = pytest.mark.skipif(
    PYG_HAS_KNN or PYG_HAS_RADIUS,
    reason="pyg-lib provides knn/radius here, so PyG does not raise without the call")


@pytest.fixture(autouse=True)
def _backend():
    """Each test runs with the backend on and leaves PyG as it found it."""
    handle = use_as_pyg_backend()
    yield handle
    restore_pyg_backend()
    assert not pyg_backend.patched_kernels()


def _batch(sizes):
    return torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes))


def knn_lists(x, y, k, batch_x, batch_y):
    """For each query, its k nearest points of x (float64 differences), nearest first,
    ties by index."""
    x64, y64 = x.double(), y.double()
    out = []
    for q in range(y.size(0)):
        cand = (batch_x == batch_y[q]).nonzero().view(-1).tolist()
        d = [(float(((x64[c] - y64[q]) ** 2).sum()), c) for c in cand]
        out.append([c for _, c in sorted(d)[:k]])
    return out


def _pairs(edge_index, query_row):
    return list(zip(edge_index[query_row].tolist(), edge_index[1 - query_row].tolist()))


def test_knn():
    torch.manual_seed(0)
    bx, by = _batch([6, 0, 9]), _batch([3, 2, 4])
    x, y = torch.randn(bx.numel(), 3), torch.randn(by.numel(), 3)
    got = torch_geometric.nn.knn(x, y, 4, bx, by)
    want = [(q, n) for q, ns in enumerate(knn_lists(x, y, 4, bx, by)) for n in ns]
    assert _pairs(got, 0) == want
    # cosine and a single graph (no batch vectors) go through as well
    assert torch.equal(torch_geometric.nn.knn(x, y, 3, cosine=True),
                       org_knn(x, y, 3, cosine=True))


@pytest.mark.parametrize("loop", [False, True])
@pytest.mark.parametrize("flow", ["source_to_target", "target_to_source"])
def test_knn_graph(loop, flow):
    torch.manual_seed(1)
    batch = _batch([5, 1, 8, 0, 3])
    x = torch.randn(batch.numel(), 2) + 1e3
    got = torch_geometric.nn.knn_graph(x, 3, batch, loop=loop, flow=flow)
    lists = knn_lists(x, x, 3 + (0 if loop else 1), batch, batch)
    want = [(q, n) for q, ns in enumerate(lists)
            for n in [m for m in ns if loop or m != q][:3]]
    assert _pairs(got, 1 if flow == "source_to_target" else 0) == want


def test_radius():
    torch.manual_seed(2)
    bx, by = _batch([7, 4, 0]), _batch([3, 0, 2])
    x, y = torch.rand(bx.numel(), 3), torch.rand(by.numel(), 3)
    got = torch_geometric.nn.radius(x, y, 0.6, bx, by, max_num_neighbors=3)
    assert _pairs(got, 0) == brute_force_radius(x, y, 0.6, bx, by, 3)
    assert got.size(1) > 0


@pytest.mark.parametrize("loop", [False, True])
def test_radius_graph(loop):
    torch.manual_seed(3)
    batch = _batch([9, 1, 6])
    x = torch.rand(batch.numel(), 3) + 1e4
    got = torch_geometric.nn.radius_graph(x, 0.7, batch, loop=loop, max_num_neighbors=4)
    assert _pairs(got, 1) == brute_force_radius(x, x, 0.7, batch, batch, 4,
                                                exclude_self=not loop)
    assert got.size(1) > 0


def test_dynamic_edge_conv():
    torch.manual_seed(4)
    mlp = torch.nn.Sequential(torch.nn.Linear(6, 8), torch.nn.ReLU(), torch.nn.Linear(8, 5))
    conv = DynamicEdgeConv(mlp, k=3)
    batch = _batch([5, 2, 6])
    x = torch.randn(batch.numel(), 3)
    out = conv(x, batch)
    lists = knn_lists(x, x, 3, batch, batch)  # the node itself included, as in PyG
    want = torch.stack([torch.stack([mlp(torch.cat([x[i], x[j] - x[i]])) for j in ns])
                        .max(0).values for i, ns in enumerate(lists)])
    torch.testing.assert_close(out, want)
    # bipartite: (sources, targets) with their own batch vectors
    bs, bt = _batch([4, 5]), _batch([2, 3])
    xs, xt = torch.randn(9, 3), torch.randn(5, 3)
    out = conv((xs, xt), (bs, bt))
    lists = knn_lists(xs, xt, 3, bs, bt)
    want = torch.stack([torch.stack([mlp(torch.cat([xt[i], xs[j] - xt[i]])) for j in ns])
                        .max(0).values for i, ns in enumerate(lists)])
    torch.testing.assert_close(out, want)


def test_gravnet_conv():
    torch.manual_seed(5)
    conv = GravNetConv(4, 6, space_dimensions=2, propagate_dimensions=3, k=3)
    batch = _batch([6, 4])
    x = torch.randn(batch.numel(), 4)
    out = conv(x, batch)
    s, h = conv.lin_s(x), conv.lin_h(x)
    rows = []
    for i, ns in enumerate(knn_lists(s.detach(), s.detach(), 3, batch, batch)):
        w = torch.exp(-10.0 * ((s[ns] - s[i]) ** 2).sum(-1))
        msg = h[ns] * w[:, None]
        rows.append(torch.cat([msg.mean(0), msg.max(0).values]))
    want = conv.lin_out1(x) + conv.lin_out2(torch.stack(rows))
    torch.testing.assert_close(out, want)


@pytest.mark.parametrize("dilation", [1, 2])
def test_xconv(dilation):
    torch.manual_seed(6)
    K = 3
    conv = XConv(8, 12, dim=3, kernel_size=K, dilation=dilation).eval()
    batch = _batch([7, 9])
    pos, x = torch.randn(batch.numel(), 3), torch.randn(batch.numel(), 8)
    out = conv(x, pos, batch)
    # XConv's forward with the neighbourhoods of a brute-force kNN (nearest first)
    lists = knn_lists(pos, pos, K * dilation, batch, batch)
    col = torch.tensor([ns[::dilation] for ns in lists]).view(-1)
    row = torch.arange(pos.size(0)).repeat_interleave(K)
    rel = pos[col] - pos[row]
    x_star = conv.mlp1(rel)
    x_star = torch.cat([x_star, x[col].view(pos.size(0), K, 8)], dim=-1)
    x_star = x_star.transpose(1, 2).contiguous()
    transform = conv.mlp2(rel.view(pos.size(0), K * 3))
    want = conv.conv(torch.matmul(x_star, transform))
    torch.testing.assert_close(out, want)


def test_knn_interpolate():
    torch.manual_seed(7)
    bx, by = _batch([6, 5]), _batch([4, 3])
    pos_x, pos_y = torch.rand(11, 2), torch.rand(7, 2)
    feat = torch.randn(11, 3)
    out = knn_interpolate(feat, pos_x, pos_y, bx, by, k=3)
    rows = []
    for q, ns in enumerate(knn_lists(pos_x, pos_y, 3, bx, by)):
        w = 1.0 / ((pos_x[ns] - pos_y[q]) ** 2).sum(-1).clamp(min=1e-16)
        rows.append((feat[ns] * w[:, None]).sum(0) / w.sum())
    torch.testing.assert_close(out, torch.stack(rows))


def test_knn_graph_transform():
    torch.manual_seed(8)
    data = Batch.from_data_list([Data(pos=torch.rand(6, 3)), Data(pos=torch.rand(4, 3))])
    out = KNNGraph(k=2)(data.clone())
    lists = knn_lists(data.pos, data.pos, 3, data.batch, data.batch)
    want = [(q, n) for q, ns in enumerate(lists) for n in [m for m in ns if m != q][:2]]
    assert _pairs(out.edge_index, 1) == want


def test_radius_graph_transform():
    torch.manual_seed(9)
    data = Data(pos=torch.rand(12, 2))
    out = RadiusGraph(r=0.4, max_num_neighbors=3)(data.clone())
    batch = torch.zeros(12, dtype=torch.long)
    want = brute_force_radius(data.pos, data.pos, 0.4, batch, batch, 3, exclude_self=True)
    assert _pairs(out.edge_index, 1) == want and len(want) > 0


@needs_no_pyg_lib
def test_restore_brings_back_the_import_errors(_backend):
    assert _backend.patched == ("knn", "radius") and _backend.active
    x = torch.rand(5, 3)
    assert torch_geometric.nn.knn_graph(x, 2).size(1) == 10
    restore_pyg_backend()
    assert not _backend.active
    assert pyg_typing.WITH_KNN is False and pyg_typing.WITH_RADIUS is False
    with pytest.raises(ImportError, match="requires 'pyg-lib"):
        torch_geometric.nn.knn_graph(x, 2)
    with pytest.raises(ImportError, match="requires 'pyg-lib"):
        torch_geometric.nn.radius_graph(x, 0.5)
    with pytest.raises(ImportError, match="requires 'pyg-lib"):
        DynamicEdgeConv(torch.nn.Linear(6, 2), k=2)
    for name in ("knn", "radius"):  # what a layer built before would call
        with pytest.raises(PyGBackendRemovedError, match=f"torch.ops.pyg.{name} is gone"):
            getattr(torch.ops.pyg, name)(x, x, None, None, 2)
    _backend.restore()  # a released handle: harmless


@needs_no_pyg_lib
def test_idempotent_and_nested(_backend):
    second = use_as_pyg_backend()
    assert second.patched == _backend.patched
    assert pyg_backend.patched_kernels() == ("knn", "radius")
    knn_kernel = torch.ops.pyg.knn
    third = use_as_pyg_backend()
    assert torch.ops.pyg.knn is knn_kernel  # nothing patched twice
    third.restore()
    third.restore()  # a second release of the same handle counts once
    _backend.restore()
    assert pyg_backend.patched_kernels()  # `second` still holds it
    assert torch_geometric.nn.knn_graph(torch.rand(4, 2), 1).size(1) == 4
    second.restore()
    assert not pyg_backend.patched_kernels()
    with pytest.raises(ImportError):
        torch_geometric.nn.knn_graph(torch.rand(4, 2), 1)


@needs_no_pyg_lib
def test_context_manager(_backend):
    restore_pyg_backend()
    x = torch.rand(6, 2)
    with use_as_pyg_backend() as handle:
        assert isinstance(handle, PyGBackend) and handle.active
        conv = GravNetConv(2, 3, 2, 2, k=2)
        assert conv(x).shape == (6, 3)
        with use_as_pyg_backend():
            pass
        assert torch_geometric.nn.radius_graph(x, 2.0).size(1) == 30  # still on
    assert not handle.active
    with pytest.raises(ImportError):
        torch_geometric.nn.radius_graph(x, 2.0)
    # a layer built inside calls the kernel in forward, which is gone again
    with pytest.raises(PyGBackendRemovedError, match="removed when its `with` block ended"):
        conv(x)


@needs_no_pyg_lib
def test_a_layer_called_after_the_block_says_what_happened(_backend):
    restore_pyg_backend()
    mlp = torch.nn.Sequential(torch.nn.Linear(6, 4))
    with use_as_pyg_backend():
        conv = DynamicEdgeConv(mlp, k=2)
    x, batch = torch.rand(6, 3), torch.zeros(6, dtype=torch.long)
    with pytest.raises(RuntimeError) as info:
        conv(x, batch)
    message = str(info.value)
    assert "removed when its `with` block ended" in message
    assert "call the layer inside the block" in message
    assert "org_pyg.nn.DynamicEdgeConv" in message
    with use_as_pyg_backend():  # a new patch replaces the message with the kernel
        assert conv(x, batch).shape == (6, 4)
    from org_pyg.nn import DynamicEdgeConv as OwnDynamicEdgeConv

    own = OwnDynamicEdgeConv(mlp, k=2)  # the drop-in needs no patch
    assert own(x, batch).shape == (6, 4)


@needs_no_pyg_lib
def test_the_patch_sets_the_environment_for_child_processes(_backend, monkeypatch):
    restore_pyg_backend()
    monkeypatch.delenv(pyg_backend.ENV_VAR, raising=False)
    with use_as_pyg_backend():
        assert os.environ[pyg_backend.ENV_VAR] == "1"
        with use_as_pyg_backend():
            pass
        assert os.environ[pyg_backend.ENV_VAR] == "1"  # the outer block still holds it
    assert pyg_backend.ENV_VAR not in os.environ
    # a value set before (e.g. in the shell) comes back as it was
    monkeypatch.setenv(pyg_backend.ENV_VAR, "0")
    with use_as_pyg_backend():
        assert os.environ[pyg_backend.ENV_VAR] == "1"
    assert os.environ[pyg_backend.ENV_VAR] == "0"


@needs_no_pyg_lib
def test_worker_init_patches_for_the_life_of_the_process(_backend):
    restore_pyg_backend()
    pyg_backend_worker_init(0)
    pyg_backend_worker_init(1)  # idempotent
    with use_as_pyg_backend():
        pass  # a block ending does not take the worker's patch away
    assert pyg_backend.patched_kernels() == ("knn", "radius")
    assert torch_geometric.nn.knn_graph(torch.rand(5, 2), 2).size(1) == 10


@needs_no_pyg_lib
def test_stale_handle_does_not_undo_a_later_patch(_backend):
    restore_pyg_backend()  # undoes everything, _backend included
    fresh = use_as_pyg_backend()
    _backend.restore()  # from before restore(): must not touch the new patch
    assert fresh.active and pyg_backend.patched_kernels()
    fresh.restore()
    assert not pyg_backend.patched_kernels()


def test_a_kernel_pyg_lib_provides_is_left_alone(monkeypatch, caplog):
    restore_pyg_backend()

    def pyg_lib_knn(*args):  # stands in for pyg-lib's kernel
        return torch.zeros(2, 0, dtype=torch.long)

    monkeypatch.setattr(pyg_typing, "WITH_KNN", True)
    monkeypatch.setattr(torch.ops.pyg, "knn", pyg_lib_knn, raising=False)
    with caplog.at_level(logging.INFO, logger="org_pyg.nn.pyg_backend"):
        handle = use_as_pyg_backend()
    assert "knn" in handle.skipped and "knn" not in handle.patched
    assert "pyg-lib provides knn" in caplog.text
    assert torch.ops.pyg.knn is pyg_lib_knn
    assert torch_geometric.nn.knn_graph(torch.rand(5, 2), 2).size(1) == 0  # pyg-lib's
    handle.restore()
    assert torch.ops.pyg.knn is pyg_lib_knn and pyg_typing.WITH_KNN is True
