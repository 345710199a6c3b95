import io

import pytest
import torch
import torchvision
from torch_geometric.data import Batch, Data
from torch_geometric.nn import global_mean_pool

from org_pyg.nn import ObjectRelationGraph, ORGConfig
from org_pyg.pose import (MapNet, ORGMapNet, ORGOnly, ORGPoseNet, PoseNet, PoseNetCriterion,
                          build_model)
from org_pyg.pose.models import MODELS, ResNetTrunk, register_model

#: The ORG branch of the small test models.
SMALL_ORG = dict(channels=[16, 16], fuse_channels=32, out_channels=32)
SMALL = dict(backbone="resnet18", conv_channels=32, image_channels=32, hidden_channels=32,
             org=SMALL_ORG)


def small_org(org=None, **kwargs):
    """A small ORGPoseNet; ``org`` entries update :data:`SMALL_ORG`."""
    cfg = dict(SMALL)
    cfg.update(kwargs)
    if "graph_branch" in kwargs:
        cfg.pop("org")
    else:
        cfg["org"] = {**SMALL_ORG, **(org or {})}
    return ORGPoseNet(**cfg)


def graphs(sizes, seed=0):
    g = torch.Generator().manual_seed(seed)
    data = []
    for n in sizes:
        x = torch.rand(n, 5, generator=g)
        x[:, 4] = torch.randint(0, 10, (n,), generator=g).float()
        data.append(Data(x=x))
    return Batch.from_data_list(data)


def images(b, size=64, seed=0):
    return torch.randn(b, 3, size, size, generator=torch.Generator().manual_seed(seed))


def n_params(module):
    return sum(p.numel() for p in module.parameters())


# -- parameter counts derived from the layer sizes ---------------------------------------
def resnet_basic_trunk_params(blocks):
    """ResNet-18/34 without the classifier: conv1 + bn1, then BasicBlocks of two 3x3
    convs with BN, and a 1x1 conv + BN shortcut where the width or stride changes."""
    n = 7 * 7 * 3 * 64 + 2 * 64
    cin = 64
    for stage, (num, c) in enumerate(zip(blocks, (64, 128, 256, 512))):
        for b in range(num):
            n += 9 * cin * c + 2 * c + 9 * c * c + 2 * c
            if (stage > 0 and b == 0) or cin != c:
                n += cin * c + 2 * c
            cin = c
    return n


def linear_bn(i, o):  # Linear without bias followed by BatchNorm (weight, bias)
    return i * o + 2 * o


def org_params(channels=(64, 64, 128, 256), fuse=1024, out=1024):
    n = 5 * 64 + 64  # encoder Linear(5, 64) with bias
    cin = 64
    for c in channels:
        n += linear_bn(2 * cin, c)  # edge MLP on [x_j - x_i, x_i]
        cin = c
    return n + linear_bn(sum(channels), fuse) + linear_bn(2 * fuse, out)


def test_resnet34_trunk_count_matches_torchvision():
    net = torchvision.models.resnet34(weights=None)
    assert resnet_basic_trunk_params((3, 4, 6, 3)) == n_params(net) - (512 * 1000 + 1000)
    assert n_params(ResNetTrunk("resnet34")) == resnet_basic_trunk_params((3, 4, 6, 3))


def test_parameter_count_paper_orgposenet():
    model = ORGPoseNet()
    trunk = resnet_basic_trunk_params((3, 4, 6, 3))
    image = 9 * 512 * 512 + 2 * 512 + linear_bn(2 * 512, 1024)
    head = linear_bn(2048, 512) + 2 * (512 * 3 + 3)
    assert n_params(model.graph_branch) == org_params()
    assert n_params(model) == trunk + image + org_params() + head
    assert n_params(ORGMapNet()) == n_params(model)


def test_parameter_count_paper_posenet():
    trunk = resnet_basic_trunk_params((3, 4, 6, 3))
    expected = trunk + 512 * 2048 + 2048 + 2 * (2048 * 3 + 3)
    assert n_params(PoseNet()) == expected
    assert n_params(MapNet()) == expected
    assert n_params(ORGOnly()) == org_params() + linear_bn(1024, 512) + 2 * (512 * 3 + 3)


# -- forward contracts ------------------------------------------------------------------
def test_orgposenet_output_and_empty_graphs():
    torch.manual_seed(0)
    model = small_org().eval()
    imgs = images(4)
    out = model(imgs, graphs([6, 0, 1, 3]))
    assert out.shape == (4, 6) and torch.isfinite(out).all()
    # in eval mode each row depends on its own image and graph only, and an empty graph
    # contributes an all-zero x_g
    alone = model(imgs[1:2], graphs([0]))
    torch.testing.assert_close(out[1], alone[0])
    x_c = model.image_branch(imgs[1:2])
    manual = model.head(torch.cat([torch.zeros(1, 32), x_c], dim=-1))
    torch.testing.assert_close(alone, manual)
    # a batch in which no image has detections, in training mode too
    model.train()
    out = model(imgs, graphs([0, 0, 0, 0]))
    assert out.shape == (4, 6) and torch.isfinite(out).all()
    # a list of Data is accepted
    assert model(imgs[:2], [Data(x=torch.rand(3, 5)), Data(x=torch.zeros(0, 5))]).shape == (2, 6)


def test_wrong_number_of_graphs_is_a_clear_error():
    model = small_org()
    with pytest.raises(ValueError, match="one graph per image: expected 3, got 2"):
        model(images(3), graphs([2, 2]))


def test_gradients_reach_the_org_branch():
    torch.manual_seed(0)
    model = small_org()
    pred = model(images(3), graphs([5, 2, 4]))
    loss, _ = PoseNetCriterion()(pred, torch.zeros(3, 6))
    loss.backward()
    for name, p in model.graph_branch.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert all(p.grad.abs().sum() > 0 for p in model.graph_branch.encoder.parameters())
    assert model.graph_branch.convs[0].lin.weight.grad.abs().sum() > 0
    assert model.image_branch.trunk.conv1.weight.grad.abs().sum() > 0


def test_state_dict_round_trip():
    torch.manual_seed(0)
    model = small_org().eval()
    imgs, g = images(2), graphs([3, 4])
    with torch.no_grad():
        model(imgs, g)
    buf = io.BytesIO()
    torch.save(model.state_dict(), buf)
    buf.seek(0)
    torch.manual_seed(1)
    other = small_org().eval()
    assert not torch.equal(other(imgs, g), model(imgs, g))
    other.load_state_dict(torch.load(buf, weights_only=True))
    torch.testing.assert_close(other(imgs, g), model(imgs, g), rtol=0, atol=0)


def test_org_layers_and_ablation_arguments():
    m0 = small_org({"layers": 0}).eval()
    assert len(m0.graph_branch.convs) == 0
    out = m0(images(2), graphs([3, 0]))
    assert out.shape == (2, 6) and torch.isfinite(out).all()

    assert ORGPoseNet(backbone="resnet18", org={"layers": 2}).graph_branch.channels == (64, 64)
    assert ORGPoseNet(backbone="resnet18", org=ORGConfig(layers=6)).graph_branch.channels == \
        (64, 64, 128, 256, 256, 256)
    m = small_org({"channels": (8, 8, 8), "k": 3, "aggr": "sum", "dynamic": False})
    org = m.graph_branch
    assert org.channels == (8, 8, 8) and org.k == 3 and org.aggr == "sum" and not org.dynamic
    assert all(conv.k == 3 for conv in org.convs)
    assert m(images(2), graphs([4, 2])).shape == (2, 6)
    m = small_org({"encoder_channels": 8, "k": 2, "loop": False})
    assert m.graph_branch.encoder.out_channels == 8 and m.graph_branch.k == 2
    assert not m.graph_branch.loop
    with pytest.raises(ValueError, match=r"org\.layers: expected an int >= 0"):
        small_org({"layers": -1})
    with pytest.raises(ValueError, match="unknown field 'org_layers'"):
        small_org({"org_layers": 2})
    # the former keyword arguments are refused, naming the new field
    with pytest.raises(ValueError, match=r"unexpected keyword argument 'k'.*k is org\.k"):
        build_model("orgposenet", backbone="resnet18", k=3)
    with pytest.raises(ValueError, match=r"org_layers is org\.layers"):
        build_model("orgonly", org_layers=2)


class MeanGraph(torch.nn.Module):
    """A user's own graph branch: a linear map and mean pooling."""

    def __init__(self, out_channels=12):
        super().__init__()
        self.out_channels = out_channels
        self.lin = torch.nn.Linear(5, out_channels)

    def forward(self, data):
        return global_mean_pool(self.lin(data.x), data.batch, data.num_graphs)


def test_custom_graph_branch():
    model = small_org(graph_branch=MeanGraph())
    assert model.graph_channels == 12
    assert model.head.fc.in_channels == 12 + 32
    assert model(images(2), graphs([3, 2])).shape == (2, 6)
    org = ObjectRelationGraph(channels=(8,), fuse_channels=8, out_channels=8)
    assert small_org(graph_branch=org).head.fc.in_channels == 8 + 32
    with pytest.raises(ValueError, match="graph_branch replaces"):
        ORGPoseNet(backbone="resnet18", graph_branch=org, org={"k": 3})
    with pytest.raises(ValueError, match="org.out_channels"):
        ORGOnly(graph_channels=16)


def test_orgonly():
    torch.manual_seed(0)
    model = ORGOnly(org=dict(channels=[16], fuse_channels=16, out_channels=16),
                    hidden_channels=16).eval()
    g = graphs([4, 0, 2])
    out = model(g)
    assert out.shape == (3, 6)
    torch.testing.assert_close(model(images(3, 32), g), out)  # images are ignored
    torch.testing.assert_close(out[1], model.head(torch.zeros(1, 16))[0])
    assert list(model.backbone_parameters()) == []


def test_posenet_output_and_eval_disables_dropout():
    torch.manual_seed(0)
    model = PoseNet(backbone="resnet18", feat_channels=64)
    imgs = images(2)
    model.train()
    model.backbone.eval()  # keep BatchNorm out of the comparison
    assert not torch.equal(model(imgs), model(imgs))
    model.eval()
    out = model(imgs)
    assert out.shape == (2, 6)
    torch.testing.assert_close(model(imgs), out, rtol=0, atol=0)
    # the head is ReLU -> dropout -> two linears on the pooled trunk feature
    feat = torch.relu(model.fc(model.backbone(imgs).mean(dim=(2, 3))))
    torch.testing.assert_close(out, torch.cat([model.fc_t(feat), model.fc_r(feat)], -1))


def test_orgposenet_eval_is_deterministic():
    model = small_org(dropout=0.5).eval()
    imgs, g = images(2), graphs([3, 1])
    torch.testing.assert_close(model(imgs, g), model(imgs, g), rtol=0, atol=0)


def test_training_batch_of_one():
    model = small_org().train()
    out = model(images(1), graphs([3]))  # BatchNorm falls back where needed
    assert out.shape == (1, 6) and torch.isfinite(out).all()
    assert PoseNet(backbone="resnet18", feat_channels=16).train()(images(1)).shape == (1, 6)
    # a single detection in the whole batch: one row for every BatchNorm of the ORG branch
    out = model(images(2), graphs([1, 0]))
    assert out.shape == (2, 6) and torch.isfinite(out).all()
    with pytest.raises(ValueError, match="training batch of 1 image"):
        model(images(1, size=32), graphs([3]))
    model.eval()
    assert model(images(1, size=32), graphs([3])).shape == (1, 6)


def test_mapnet_frames_in_row_major_order():
    torch.manual_seed(0)
    inner = small_org().eval()
    model = ORGMapNet(inner).eval()
    B, S = 2, 3
    imgs = torch.randn(B, S, 3, 64, 64)
    sizes = [3, 0, 5, 2, 4, 1]
    g = graphs(sizes)
    out = model(imgs, g)
    assert out.shape == (B, S, 6)
    for b in range(B):
        for s in range(S):
            single = inner(imgs[b, s:s + 1], Batch.from_data_list([g.get_example(b * S + s)]))
            torch.testing.assert_close(out[b, s], single[0], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="expected 6, got 5"):
        model(imgs, graphs(sizes[:5]))
    with pytest.raises(ValueError, match=r"\[B, S, 3, H, W\]"):
        model(imgs[0], g)

    mapnet = MapNet(backbone="resnet18", feat_channels=16).eval()
    out = mapnet(imgs)
    assert out.shape == (B, S, 6)
    torch.testing.assert_close(out[1, 2], mapnet.model(imgs[1, 2:3])[0], atol=1e-5, rtol=1e-5)


def test_build_model_registry():
    assert set(MODELS) >= {"posenet", "mapnet", "orgposenet", "orgmapnet", "orgonly"}
    assert isinstance(build_model("posenet", backbone="resnet18"), PoseNet)
    m = build_model("mapnet", backbone="resnet18")
    assert isinstance(m, MapNet) and isinstance(m.model, PoseNet)
    m = build_model("ORGMapNet", **SMALL)
    assert isinstance(m, ORGMapNet) and isinstance(m.model, ORGPoseNet)
    m = build_model("orgposenet", **dict(SMALL, org=dict(SMALL_ORG, layers=1, k=3)))
    assert m.graph_branch.channels == (16,) and m.graph_branch.k == 3
    assert isinstance(build_model("orgonly", org=ORGConfig(fuse_channels=8, out_channels=8)),
                      ORGOnly)
    with pytest.raises(ValueError, match="unknown model 'posenet2'"):
        build_model("posenet2")
    with pytest.raises(ValueError, match="bad configuration for model 'posenet'"):
        build_model("posenet", widths=3)

    @register_model("tiny-test-model")
    def tiny(**cfg):
        return ORGOnly(org={"fuse_channels": 8, "out_channels": 8}, **cfg)

    try:
        assert isinstance(build_model("tiny-test-model", hidden_channels=4), ORGOnly)
        with pytest.raises(ValueError, match="already registered"):
            register_model("tiny-test-model")(tiny)
    finally:
        MODELS.pop("tiny-test-model")


def test_freeze_trunk_up_to_a_stage():
    from org_pyg.pose.models import TRUNK_STAGES, freeze_trunk

    model = PoseNet(backbone="resnet18")
    trunk = freeze_trunk(model, "layer2")
    model.train()
    assert trunk.frozen_stages == TRUNK_STAGES[:3] and not trunk.frozen
    assert not trunk.bn1.training and not trunk.layer2.training and trunk.layer3.training
    assert not any(p.requires_grad for p in trunk.layer1.parameters())
    assert all(p.requires_grad for p in trunk.layer3.parameters())
    x = torch.rand(2, 3, 64, 64)
    model(x)[:, :3].sum().backward()  # the backward pass stops at layer3
    assert trunk.conv1.weight.grad is None and trunk.layer3[0].conv1.weight.grad is not None
    stats = trunk.layer1[0].bn1.running_mean.clone()
    model(x)
    assert torch.equal(trunk.layer1[0].bn1.running_mean, stats)  # eval mode: no update
    assert freeze_trunk(model, "stem").frozen_stages == TRUNK_STAGES[:3]  # never undone
    assert freeze_trunk(PoseNet(backbone="resnet18")).frozen  # the default: all of it
    with pytest.raises(ValueError, match="stages are stem, layer1.*got 'layer5'"):
        freeze_trunk(model, "layer5")


def test_unknown_backbone():
    with pytest.raises(ValueError, match="backbone must be one of"):
        PoseNet(backbone="vgg16")


# -- local backbone weights -------------------------------------------------------------
def test_local_backbone_weights(tmp_path):
    torch.manual_seed(3)
    ref = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18.pth"
    torch.save(ref.state_dict(), path)
    model = PoseNet(backbone="resnet18", backbone_weights=path)
    torch.testing.assert_close(model.backbone.conv1.weight, ref.conv1.weight)
    torch.testing.assert_close(model.backbone.layer4[1].bn2.running_var,
                               ref.layer4[1].bn2.running_var)
    org = small_org(backbone_weights=str(path))
    torch.testing.assert_close(org.image_branch.trunk.layer3[0].conv1.weight,
                               ref.layer3[0].conv1.weight)

    # without the classifier
    trunk_only = {k: v for k, v in ref.state_dict().items() if not k.startswith("fc.")}
    torch.save(trunk_only, tmp_path / "trunk.pth")
    ResNetTrunk("resnet18", tmp_path / "trunk.pth")

    # wrong shapes, missing keys, wrong content, missing file
    bad = dict(trunk_only)
    bad["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match=r"bad\.pth.*does not fit torchvision resnet18.*"
                                         r"shape mismatches \(conv1\.weight"):
        PoseNet(backbone="resnet18", backbone_weights=tmp_path / "bad.pth")
    with pytest.raises(ValueError, match=r"resnet18\.pth.*does not fit torchvision resnet34.*"
                                         r"missing keys"):
        PoseNet(backbone="resnet34", backbone_weights=path)
    torch.save([1, 2, 3], tmp_path / "list.pth")
    with pytest.raises(ValueError, match=r"list\.pth.*expected a state dict"):
        PoseNet(backbone="resnet18", backbone_weights=tmp_path / "list.pth")
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        PoseNet(backbone="resnet18", backbone_weights=tmp_path / "nope.pth")


# -- device and overfitting -------------------------------------------------------------
def test_runs_on_device(device):
    torch.manual_seed(0)
    model = small_org().to(device)
    out = model(images(2).to(device), graphs([3, 0]))  # graphs are moved to the images' device
    assert out.device.type == device.type and out.shape == (2, 6)


@pytest.mark.slow
def test_overfit_eight_samples():
    torch.manual_seed(0)
    model = small_org(dict(out_channels=16, fuse_channels=16, channels=(16, 16)), dropout=0.0,
                      conv_channels=16, image_channels=16, hidden_channels=32)
    imgs = images(8, size=32, seed=1)
    g = graphs([4, 3, 0, 5, 2, 6, 1, 3], seed=2)
    target = torch.randn(8, 6, generator=torch.Generator().manual_seed(3))
    crit = PoseNetCriterion(beta=0.0, gamma=0.0, learn_beta=False, learn_gamma=False)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    model.train()
    first = None
    for _ in range(150):
        loss, _ = crit(model(imgs, g), target)
        first = float(loss.detach()) if first is None else first
        if float(loss.detach()) < first / 10:
            break
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < first / 10


# -- fusion: image dropout and a graph branch started from another model -----------------
def test_image_dropout_zeroes_the_image_feature_in_training_only():
    torch.manual_seed(0)
    model = small_org(image_dropout=0.999, dropout=0.0)
    g = graphs([4, 3])
    model.train()
    torch.manual_seed(1)
    a = model(images(2, seed=1), g)
    torch.manual_seed(1)
    b = model(images(2, seed=2), g)
    assert torch.allclose(a, b)  # the images never reach the head
    model.eval()
    assert not torch.allclose(model(images(2, seed=1), g), model(images(2, seed=2), g))
    plain = small_org(dropout=0.0).train()
    assert not torch.allclose(plain(images(2, seed=1), g), plain(images(2, seed=2), g))
    with pytest.raises(ValueError, match="image_dropout"):
        small_org(image_dropout=1.0)


def test_graph_dropout_zeroes_the_graph_feature_never_both():
    torch.manual_seed(0)
    model = small_org(graph_dropout=0.999, dropout=0.0)
    model.train()
    imgs = images(2, seed=1)
    torch.manual_seed(1)
    a = model(imgs, graphs([4, 3]))
    torch.manual_seed(1)
    b = model(imgs, graphs([6, 2]))
    assert torch.allclose(a, b)  # the graphs never reach the head
    model.eval()
    assert not torch.allclose(model(imgs, graphs([4, 3])), model(imgs, graphs([6, 2])))
    # one draw per frame splits the frames: image dropped, graph dropped, or neither
    both = small_org(image_dropout=0.5, graph_dropout=0.49, dropout=0.0).train()
    seen = set()
    calls = []
    both.head.register_forward_pre_hook(lambda m, args: calls.append(args[0].detach()))
    for seed in range(8):
        torch.manual_seed(seed)
        both(images(4, seed=seed), graphs([3, 2, 4, 5]))
    width = both.graph_channels
    for feat in calls:
        no_graph = (feat[:, :width] == 0).all(1)
        no_image = (feat[:, width:] == 0).all(1)
        assert not bool((no_graph & no_image).any())
        seen.update(zip(no_graph.tolist(), no_image.tolist()))
    assert {(True, False), (False, True)} <= seen
    for kwargs in ({"graph_dropout": 1.0}, {"graph_dropout": -0.1},
                   {"image_dropout": 0.5, "graph_dropout": 0.5}):
        with pytest.raises(ValueError, match="dropout"):
            small_org(**kwargs)


def test_graph_branch_state_moves_from_orgonly_to_orgposenet():
    from org_pyg.pose.models import graph_branch_of, load_graph_branch_state

    graph_cfg = {k: v for k, v in SMALL.items() if k in ("org", "hidden_channels")}
    torch.manual_seed(0)
    donor = ORGOnly(**graph_cfg)
    torch.manual_seed(1)
    model = small_org()
    load_graph_branch_state(graph_branch_of(model), donor.state_dict(), "donor")
    for (k, v), (k2, v2) in zip(graph_branch_of(model).state_dict().items(),
                                donor.graph_branch.state_dict().items()):
        assert k == k2 and torch.equal(v, v2)
    mapnet = ORGMapNet(**SMALL)
    load_graph_branch_state(graph_branch_of(mapnet), model.state_dict(), "model")
    assert torch.equal(graph_branch_of(mapnet).fuse.lin.weight, donor.graph_branch.fuse.lin.weight)
    other = ORGOnly(**dict(graph_cfg, org=dict(SMALL_ORG, fuse_channels=64)))
    with pytest.raises(ValueError, match="shapes differ"):
        load_graph_branch_state(graph_branch_of(model), other.state_dict(), "other.pt")
    with pytest.raises(ValueError, match="no graph branch"):
        graph_branch_of(PoseNet(backbone="resnet18"))


def test_orgposenet_started_from_orgonly_predicts_what_it_predicts():
    from org_pyg.pose.models import start_from_graph_model

    graph_cfg = {k: v for k, v in SMALL.items() if k in ("org", "hidden_channels")}
    torch.manual_seed(0)
    donor = ORGOnly(**graph_cfg).eval()
    g = graphs([4, 0, 3])
    # train the donor's BatchNorm statistics away from their initial values
    donor.train()
    for _ in range(3):
        donor(graphs([5, 6, 2], seed=1))
    donor.eval()
    for model in (small_org(), ORGMapNet(**SMALL)):
        start_from_graph_model(model, donor.state_dict(), "donor")
        model.eval()
        net = getattr(model, "model", model)
        assert torch.allclose(net(images(3), g), donor(g), atol=1e-5)
        assert torch.allclose(net(images(3, seed=5), g), donor(g), atol=1e-5)
    # a donor with the same head shape is copied whole
    fused, other = small_org(), small_org()
    start_from_graph_model(fused, other.state_dict(), "other")
    assert torch.equal(fused.head.fc.lin.weight, other.head.fc.lin.weight)
    with pytest.raises(ValueError, match="no graph branch"):
        start_from_graph_model(PoseNet(backbone="resnet18"), donor.state_dict(), "donor")
