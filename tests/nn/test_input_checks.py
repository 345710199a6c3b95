"""Bad inputs to the layers get a ValueError that says what is wrong:
a graph count smaller than the batch needs, float64 node features into float32
parameters, out-of-range class ids, and NaN / inf nodes with `check_inputs=True`;
integer node features are converted."""
import re

import pytest
import torch

from org_pyg.nn import (DetectionEncoder, DynamicEdgeConv, ObjectRelationConv,
                        ObjectRelationGraph, ORGConfig, knn, knn_graph, radius_graph)
from org_pyg.nn.pool import global_max_pool, global_mean_pool


def _org(**kwargs):
    torch.manual_seed(0)
    return ObjectRelationGraph(channels=(8, 8), fuse_channels=8, out_channels=4, k=2,
                               **kwargs).eval()


def _inputs():
    x = torch.tensor([[1, 2, 3, 4, 0], [2, 1, 1, 3, 1], [0, 0, 2, 2, 2],
                      [3, 1, 0, 1, 1], [1, 1, 1, 1, 0], [2, 3, 1, 0, 2]])
    return x, torch.tensor([0, 0, 0, 1, 1, 1])


# --------------------------------------------------------------------------- graph counts
@pytest.mark.parametrize("pool", [global_max_pool, global_mean_pool])
def test_pool_size_smaller_than_the_batch_is_a_value_error(pool):
    x, batch = torch.rand(3, 2), torch.tensor([0, 1, 1])
    with pytest.raises(ValueError, match=re.escape(
            f"{pool.__name__}: size=1 but batch holds graph index 1 (needs size >= 2)")):
        pool(x, batch, size=1)
    with pytest.raises(ValueError, match="size must be an int >= 0"):
        pool(x, batch, size=-1)
    with pytest.raises(ValueError, match="batch has 2 entries but x has 3 nodes"):
        pool(x, batch[:2], size=2)
    with pytest.raises(ValueError, match="negative graph index -1"):
        pool(x, torch.tensor([-1, 0, 0]), size=2)
    assert pool(x, batch, size=3).shape == (3, 2)  # a trailing empty graph is fine
    assert pool(x, batch, size=torch.tensor(2)).shape == (2, 2)


def test_org_num_graphs_smaller_than_the_batch_is_a_value_error():
    org = _org()
    x, batch = _inputs()
    with pytest.raises(ValueError, match=re.escape(
            "ObjectRelationGraph: num_graphs=1 but batch holds graph index 1 "
            "(needs num_graphs >= 2)")):
        org(x, batch, 1)
    with pytest.raises(ValueError, match="ObjectRelationGraph: num_graphs must be an int >= 0"):
        org(x, batch, -1)
    assert org(x[:0], batch[:0], 2).shape == (2, 4)  # no nodes: zero rows
    out = org(x, batch, 3)
    assert out.shape == (3, 4) and torch.all(out[2] == 0)


def test_knn_and_radius_batch_size_smaller_than_the_batch_is_a_value_error():
    x, batch = torch.rand(4, 2), torch.tensor([0, 0, 1, 1])
    with pytest.raises(ValueError, match="batch_size=1 but the batch vectors index 2 graphs"):
        knn_graph(x, 1, batch, batch_size=1)
    with pytest.raises(ValueError, match="batch_size=1"):
        knn(x, x, 1, batch, batch, batch_size=1)
    with pytest.raises(ValueError, match="batch_size=1"):
        radius_graph(x, 0.5, batch, batch_size=1)
    assert knn_graph(x, 1, batch, batch_size=3).shape == (2, 4)


# --------------------------------------------------------------------------- dtypes
def _modules():
    torch.manual_seed(0)
    lin = torch.nn.Linear(10, 3)
    return [
        ("ObjectRelationGraph", _org(), lambda m, x, b: m(x, b, 2)),
        ("ObjectRelationConv", ObjectRelationConv(5, 3, k=2).eval(), lambda m, x, b: m(x, b)),
        ("DynamicEdgeConv", DynamicEdgeConv(lin, k=2), lambda m, x, b: m(x, b)),
        ("DetectionEncoder", DetectionEncoder(5, 4, class_encoding="embedding",
                                              num_classes=3), lambda m, x, b: m(x)),
    ]


@pytest.mark.parametrize("name, module, call", _modules(), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_integer_x_is_converted_to_the_parameter_dtype(name, module, call):
    x, batch = _inputs()
    assert x.dtype == torch.int64
    out = call(module, x, batch)
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, call(module, x.float(), batch), rtol=0, atol=0)
    assert call(module, x.int(), batch).dtype == torch.float32


@pytest.mark.parametrize("name, module, call", _modules(), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_float64_x_into_float32_parameters_is_a_clear_error(name, module, call):
    x, batch = _inputs()
    with pytest.raises(ValueError, match=re.escape(
            f"{name}: x is float64 but the parameters are float32; pass x.float(), or "
            f"convert the module with .double()")):
        call(module, x.double(), batch)
    module.double()
    assert call(module, x.double(), batch).dtype == torch.float64
    assert call(module, x, batch).dtype == torch.float64  # integers: the new dtype
    # float32 into float64 parameters widens, losslessly
    torch.testing.assert_close(call(module, x.float(), batch), call(module, x.double(), batch),
                               rtol=0, atol=0)


def test_bfloat16_x_is_kept_under_autocast_and_widened_outside_it():
    conv = ObjectRelationConv(5, 3, k=2).eval()
    x, batch = _inputs()
    low = x.to(torch.bfloat16)
    outside = conv(low, batch)
    assert outside.dtype == torch.float32
    torch.testing.assert_close(outside, conv(low.float(), batch), rtol=0, atol=0)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert conv(low, batch).dtype == torch.bfloat16
        with pytest.raises(ValueError, match="x is float64"):
            conv(x.double(), batch)


# --------------------------------------------------------------------------- class ids
@pytest.mark.parametrize("encoding", ["embedding", "onehot"])
def test_an_out_of_range_class_id_is_a_value_error_not_an_index_error(encoding):
    enc = DetectionEncoder(5, 4, class_encoding=encoding, num_classes=3)
    x, batch = _inputs()
    x[4, 4] = 9999
    with pytest.raises(ValueError, match=re.escape(
            "class ids (last column of x) must be integers in [0, 3); got values in "
            "[0.0, 9999.0]")):
        enc(x)
    org = _org(class_encoding=encoding, num_classes=3)
    with pytest.raises(ValueError, match=r"must be integers in \[0, 3\)"):
        org(x, batch, 2)
    x[4, 4] = 2
    assert enc(x).shape == (6, 4)


# --------------------------------------------------------------------------- NaN / inf
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_check_inputs_names_the_node_and_graph(bad):
    x, batch = _inputs()
    x = x.float()
    x[4, 2] = bad
    x[5, 0] = bad
    org = _org(check_inputs=True)
    with pytest.raises(ValueError, match=re.escape(
            f"ObjectRelationGraph: x holds {bad} at node 4 (node 1 of graph 1), column 2; "
            f"2 nodes in all; node features must be finite")):
        org(x, batch, 2)
    x[5, 0] = 0.0
    with pytest.raises(ValueError, match=re.escape("at node 4 (node 1 of graph 1), column 2; "
                                                   "node features must be finite")):
        org(x, batch, 2)
    org.check_inputs = False  # off: the NaN reaches the output of its own graph only
    out = org(x, batch, 2)
    assert torch.isfinite(out[0]).all() and not torch.isfinite(out[1]).all()


def test_check_inputs_is_off_by_default_and_not_an_org_setting():
    x, batch = _inputs()
    assert _org().check_inputs is False
    org = ObjectRelationGraph.from_config(ORGConfig(layers=1, channels=[4], k=2),
                                          check_inputs=True)
    assert org.check_inputs is True
    assert "check_inputs" not in {f for f in ORGConfig.__dataclass_fields__}
    org.eval()
    assert org(x, batch, 2).shape == (2, 1024)  # clean inputs pass the check


def test_a_nan_node_in_training_mode_poisons_the_running_statistics():
    """What docs/layers.md says happens without the check."""
    x, batch = _inputs()
    x = x.float()
    org = _org()
    clean = org(x, batch, 2)
    assert torch.isfinite(clean).all()
    bad = x.clone()
    bad[4, 2] = float("nan")
    org.train()
    assert not torch.isfinite(org(bad, batch, 2)[0]).all()  # graph 0 has no NaN node
    org.eval()
    assert not torch.isfinite(org(x, batch, 2)).all()  # clean input, NaN running stats
