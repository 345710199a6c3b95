import pytest
import torch
from torch_geometric.data import Batch, Data
from torch_geometric.nn import GATConv, Sequential, global_mean_pool

from org_pyg.nn import DetectionEncoder, ObjectRelationConv, ObjectRelationGraph, knn_table

from .helpers import batch_of

SMALL = dict(channels=(8, 8, 16), fuse_channels=32, out_channels=12, encoder_channels=8)


def _org(**kwargs):
    torch.manual_seed(0)
    return ObjectRelationGraph(**{**SMALL, **kwargs})


def _warm_up(org, data):
    """Run a few training batches so BatchNorm running stats are not the defaults."""
    org.train()
    with torch.no_grad():
        for _ in range(3):
            org(data)
    return org.eval()


def test_paper_configuration():
    org = ObjectRelationGraph()
    widths = [c.out_channels for c in org.convs]
    assert widths == [64, 64, 128, 256]
    assert org.fuse.lin.in_features == 512 and org.fuse.lin.out_features == 1024
    assert org.head.lin.in_features == 2048 and org.out_channels == 1024
    assert org.convs[0].in_channels == 64 and org.convs[0].k == 5
    out = org(batch_of([3, 9]))
    assert out.shape == (2, 1024)
    assert "channels=(64, 64, 128, 256)" in repr(org)


def test_empty_graphs_give_zero_rows_and_no_stats(device):
    data = batch_of([0, 4, 0, 6, 0], device=device)
    org = _org().to(device).train()
    out = org(data)
    assert out.shape == (5, 12)
    assert torch.all(out[[0, 2, 4]] == 0)
    assert torch.all(out[[1, 3]].abs().sum(-1) > 0)
    # empty graphs do not enter the head's batch statistics
    again = _org().to(device).train()(batch_of([4, 6], device=device))
    # the head's matmul has 5 rows here and 2 there: equal up to its rounding, which
    # a norm over two rows magnifies
    torch.testing.assert_close(out[[1, 3]], again, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("sizes", [[1], [3], [0, 1], [0, 0], [0]])
def test_tiny_training_batches_do_not_crash(sizes):
    org = _org().train()
    out = org(batch_of(sizes))
    assert out.shape == (len(sizes), 12) and torch.isfinite(out).all()
    nonempty = torch.tensor(sizes) > 0
    assert torch.all(out[~nonempty] == 0) and torch.all(out[nonempty].abs().sum(-1) > 0)
    if nonempty.any():
        out.sum().backward()
        assert org.convs[0].lin.weight.grad is not None


def test_gradients_reach_every_layer():
    org = _org().train()
    org(batch_of([5, 7, 2])).square().sum().backward()
    for name, p in org.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("dynamic", [True, False])
@pytest.mark.parametrize("aggr", ["max", "sum", "mean"])
def test_permutation_invariance(dynamic, aggr):
    data = batch_of([6, 9, 4], seed=1)
    org = _warm_up(_org(dynamic=dynamic, aggr=aggr), data)
    perm = torch.cat([torch.randperm(6), 6 + torch.randperm(9), 15 + torch.randperm(4)])
    with torch.no_grad():
        torch.testing.assert_close(org(data.x[perm], data.batch, 3), org(data))


def test_batch_rows_equal_graphs_alone():
    sizes = [5, 0, 8, 1, 3]
    data = batch_of(sizes, seed=2)
    org = _warm_up(_org(), data)
    with torch.no_grad():
        together = org(data)
        for i, graph in enumerate(data.to_data_list()):
            alone = org(Batch.from_data_list([graph]))
            torch.testing.assert_close(together[i:i + 1], alone)


def test_static_graph_is_the_first_layers_graph():
    data = batch_of([7, 6], seed=3)
    org = _warm_up(_org(dynamic=False), data)
    with torch.no_grad():
        h = org.encoder(data.x)
        table = knn_table(h, None, org.k, data.batch, loop=True)
        outs = []
        for conv in org.convs:
            h = conv(h, data.batch, edge_index=table)
            outs.append(h)
        manual = org.fuse(torch.cat(outs, -1))
        torch.testing.assert_close(org.node_features(data.x, data.batch), manual)
        dynamic = _warm_up(_org(dynamic=True), data)
        assert not torch.allclose(dynamic.node_features(data.x, data.batch), manual)


def test_zero_layers_is_encoder_fuse_pool():
    org = _org(channels=())
    assert len(org.convs) == 0 and org.fuse.lin.in_features == 8
    out = org(batch_of([4, 0, 2]))
    assert out.shape == (3, 12) and torch.all(out[1] == 0)


def test_data_and_tensor_calls_agree():
    data = batch_of([4, 5])
    org = _warm_up(_org(), data)
    with torch.no_grad():
        torch.testing.assert_close(org(data), org(data.x, data.batch, data.num_graphs))
        single = Data(x=data.x[:4])
        torch.testing.assert_close(org(single), org(data)[:1])


def test_score_feature_reads_the_detection_scores():
    """With ``score_feature`` each node's score joins its input before the class id:
    the output depends on the scores (without it, it does not), the tensor call
    takes them as ``score=``, and a batch without scores is a clear error."""
    data = batch_of([4, 5])
    data.score = torch.rand(data.num_nodes, generator=torch.Generator().manual_seed(1))
    org = _warm_up(_org(score_feature=True), data)
    assert org.encoder.in_channels == 6 and org.in_channels == 5
    other = data.clone()
    other.score = 1.0 - data.score
    with torch.no_grad():
        out = org(data)
        assert not torch.allclose(out, org(other))
        torch.testing.assert_close(out, org(data.x, data.batch, data.num_graphs,
                                            score=data.score))
        # a score= given with a Data batch is the one used
        torch.testing.assert_close(org(data, score=other.score), org(other))
        plain = _warm_up(_org(), data)
        torch.testing.assert_close(plain(data), plain(other))  # scores ignored
    bare = batch_of([4, 5])
    with pytest.raises(ValueError, match="score_feature=True needs each detection's score"):
        org(bare)
    with pytest.raises(ValueError, match=r"score must have shape \[9\]"):
        org(data.x, data.batch, 2, score=data.score[:3])
    built = ObjectRelationGraph.from_config({"score_feature": True, "channels": [8]})
    assert built.score_feature and built.encoder.in_channels == 6
    # check_inputs names the user's column of a NaN, and a NaN score as the score's
    org.check_inputs = True
    nan_x = data.clone()
    nan_x.x[2, 4] = float("nan")
    with pytest.raises(ValueError, match="at node 2 .*column 4"):
        org(nan_x)
    nan_score = data.clone()
    nan_score.score[3] = float("inf")
    with pytest.raises(ValueError, match="score holds inf at node 3"):
        org(nan_score)


def test_user_conv_in_place_of_object_relation_conv():
    org = _org(conv=lambda i, o: GATConv(i, o, heads=1))
    assert all(isinstance(c, GATConv) for c in org.convs)
    out = org(batch_of([5, 3, 0]))
    assert out.shape == (3, 12) and torch.all(out[2] == 0)
    out.sum().backward()
    assert org.convs[0].lin.weight.grad.abs().sum() > 0


def test_inside_pyg_sequential():
    org = _org()
    model = Sequential("x, batch, num_graphs", [
        (org, "x, batch, num_graphs -> g"),
        (torch.nn.Linear(12, 3), "g -> y"),
    ])
    data = batch_of([4, 6])
    assert model(data.x, data.batch, data.num_graphs).shape == (2, 3)


def test_conv_composes_with_stock_pyg_pooling():
    data = batch_of([4, 6])
    conv = ObjectRelationConv(5, 8)
    pooled = global_mean_pool(conv(data.x, data.batch), data.batch)
    assert pooled.shape == (2, 8)


def test_gradcheck_float64():
    torch.manual_seed(5)
    org = ObjectRelationGraph(channels=(4, 4), fuse_channels=6, out_channels=3,
                              encoder_channels=4).double()
    data = batch_of([4, 3], dtype=torch.float64, seed=5)
    x = data.x.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda v: org(v, data.batch, 2), (x,), eps=1e-6, atol=1e-5)


def test_bad_input():
    org = _org()
    with pytest.raises(ValueError, match=r"\[num_nodes, 5\]"):
        org(torch.rand(3, 4))
    with pytest.raises(ValueError, match="no node features"):
        org(Data(num_nodes=3))


def test_detection_encoder_class_encodings():
    x = torch.tensor([[0.5, 0.5, 0.1, 0.2, 2.0], [0.1, 0.9, 0.3, 0.3, 0.0]])
    scalar = DetectionEncoder(out_channels=4, act=None)
    torch.testing.assert_close(scalar(x), x @ scalar.block.lin.weight.t() + scalar.block.lin.bias)
    onehot = DetectionEncoder(out_channels=4, class_encoding="onehot", num_classes=3, act=None)
    w, b = onehot.block.lin.weight, onehot.block.lin.bias
    expected = x[:, :4] @ w[:, :4].t() + w[:, 4:].t()[[2, 0]] + b
    torch.testing.assert_close(onehot(x), expected)
    emb = DetectionEncoder(out_channels=4, class_encoding="embedding", num_classes=3,
                           embedding_dim=2, act=None)
    w, b = emb.block.lin.weight, emb.block.lin.bias
    expected = x[:, :4] @ w[:, :4].t() + emb.embedding.weight[[2, 0]] @ w[:, 4:].t() + b
    torch.testing.assert_close(emb(x), expected)


def test_detection_encoder_errors():
    with pytest.raises(ValueError, match="num_classes"):
        DetectionEncoder(class_encoding="embedding")
    enc = DetectionEncoder(class_encoding="onehot", num_classes=3)
    with pytest.raises(ValueError, match=r"class ids .* \[0, 3\)"):
        enc(torch.tensor([[0.5, 0.5, 0.1, 0.1, 3.0]]))
    with pytest.raises(ValueError, match="class ids"):
        enc(torch.tensor([[0.5, 0.5, 0.1, 0.1, 1.5]]))


def test_org_with_embedding_encoder():
    enc = DetectionEncoder(out_channels=8, class_encoding="embedding", num_classes=4)
    org = _org(encoder=enc)
    data = batch_of([3, 4])
    data.x[:, -1] = torch.tensor([0, 1, 2, 3, 3, 2, 1], dtype=torch.float32)
    assert org(data).shape == (2, 12)


def test_class_encoding_by_name():
    org = _org(class_encoding="onehot", num_classes=4)
    assert org.encoder.class_encoding == "onehot" and org.encoder.num_classes == 4
    data = batch_of([3])
    data.x[:, -1] = torch.tensor([0.0, 3.0, 1.0])
    assert org(data).shape == (1, 12)
    with pytest.raises(ValueError, match="num_classes"):
        _org(class_encoding="embedding")
