import math

import pytest
import torch

from org_pyg.pose import MapNetCriterion, PoseNetCriterion, param_groups
from org_pyg.pose.models import ORGMapNet, ORGOnly, PoseNet


def test_posenet_criterion_matches_formula():
    crit = PoseNetCriterion(beta=0.5, gamma=-1.0, rotation_weight=2.0)
    pred = torch.tensor([[1.0, 2.0, 3.0, 0.1, 0.2, 0.3],
                         [0.0, 0.0, -1.0, 0.0, 0.0, 0.0]])
    target = torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                           [1.0, 0.0, 0.0, 0.0, 0.0, 0.6]])
    l1_t = (1 + 2 + 3 + 1 + 0 + 1) / 6
    l1_r = (0.1 + 0.2 + 0.3 + 0 + 0 + 0.6) / 6
    expected = math.exp(-0.5) * l1_t + 0.5 + math.exp(1.0) * 2.0 * l1_r - 1.0
    loss, parts = crit(pred, target)
    assert loss.dim() == 0
    assert abs(float(loss.detach()) - expected) < 1e-6
    assert abs(float(parts["t"]) - l1_t) < 1e-6
    assert abs(float(parts["r"]) - l1_r) < 1e-6
    assert float(parts["beta"]) == 0.5 and float(parts["gamma"]) == -1.0

    loss.backward()
    # d/dbeta = 1 - e^-beta L1(t),  d/dgamma = 1 - e^-gamma w L1(r)
    assert abs(float(crit.beta.grad) - (1 - math.exp(-0.5) * l1_t)) < 1e-6
    assert abs(float(crit.gamma.grad) - (1 - math.exp(1.0) * 2.0 * l1_r)) < 1e-6


def test_posenet_criterion_defaults_and_fixed_weights():
    crit = PoseNetCriterion()
    assert crit.beta.item() == 0.0 and crit.gamma.item() == -3.0
    assert {n for n, _ in crit.named_parameters()} == {"beta", "gamma"}
    fixed = PoseNetCriterion(beta=1.0, learn_beta=False, learn_gamma=False)
    assert list(fixed.parameters()) == []
    assert set(fixed.state_dict()) == {"beta", "gamma"}
    pred, target = torch.zeros(3, 6), torch.ones(3, 6)
    loss, _ = fixed(pred, target)
    assert abs(float(loss.detach()) - (math.exp(-1.0) + 1.0 + math.exp(3.0) - 3.0)) < 1e-5
    with pytest.raises(ValueError, match="pred must have shape"):
        crit(torch.zeros(3, 7), torch.zeros(3, 7))
    with pytest.raises(ValueError, match="same shape"):
        crit(torch.zeros(3, 6), torch.zeros(2, 6))


def test_mapnet_criterion_difference_matches_formula():
    crit = MapNetCriterion(beta=0.0, gamma=-3.0, rel_beta=0.2, rel_gamma=-2.0)
    pred = torch.tensor([[[0.0, 0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0, 0.1], [3.0, 0, 0, 0, 0, 0.1]]])
    target = torch.zeros(1, 3, 6)
    # absolute: mean over 9 translation / 9 rotation entries
    abs_t, abs_r = 4.0 / 9, 0.2 / 9
    abs_term = abs_t + 0.0 + math.exp(3.0) * abs_r - 3.0
    # relative (consecutive differences): v = (1,0,0,0,0,0.1), (2,0,0,0,0,0); targets 0
    rel_t, rel_r = 3.0 / 6, 0.1 / 6
    rel_term = math.exp(-0.2) * rel_t + 0.2 + math.exp(2.0) * rel_r - 2.0
    loss, parts = crit(pred, target)
    assert abs(float(loss.detach()) - (abs_term + rel_term)) < 1e-5
    assert abs(float(parts["abs"]) - abs_term) < 1e-5
    assert abs(float(parts["rel"]) - rel_term) < 1e-5
    assert abs(float(parts["rel_t"]) - rel_t) < 1e-6

    loss.backward()
    for name in ("beta", "gamma", "rel_beta", "rel_gamma"):
        assert getattr(crit, name).grad is not None
    assert abs(float(crit.rel_beta.grad) - (1 - math.exp(-0.2) * rel_t)) < 1e-5


def test_mapnet_criterion_default_weights_and_pairs():
    crit = MapNetCriterion()
    assert crit.relative == "difference" and crit.pairs == "consecutive"
    assert [getattr(crit, n).item() for n in ("beta", "gamma", "rel_beta", "rel_gamma")] == \
        [0.0, -3.0, 0.0, -3.0]
    i, j = crit.pair_indices(4)
    assert i.tolist() == [0, 1, 2] and j.tolist() == [1, 2, 3]
    i, j = MapNetCriterion(pairs="all").pair_indices(3)
    assert sorted(zip(i.tolist(), j.tolist())) == [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    with pytest.raises(ValueError, match="relative"):
        MapNetCriterion(relative="lie")
    with pytest.raises(ValueError, match="at least 2 frames"):
        crit(torch.zeros(2, 1, 6), torch.zeros(2, 1, 6))
    with pytest.raises(ValueError, match=r"\[B, S, 6\]"):
        crit(torch.zeros(2, 6), torch.zeros(2, 6))


def test_mapnet_criterion_geometric_relative_pose():
    def pose(t, theta):  # rotation by theta about z
        return [*t, 0.0, 0.0, theta / 2]

    a, b = math.radians(90), math.radians(120)
    pred = torch.tensor([[pose((1.0, 0.0, 0.0), a), pose((1.0, 2.0, 0.0), b)]], dtype=torch.float64)
    target = torch.zeros(1, 2, 6, dtype=torch.float64)
    crit = MapNetCriterion(relative="geometric", learn_beta=False, learn_gamma=False,
                           rel_gamma=0.0).double()
    rel = crit.relative_poses(pred)
    # R_z(90)^T (0, 2, 0) = (2, 0, 0); relative rotation 30 degrees about z
    expected = torch.tensor([[[2.0, 0.0, 0.0, 0.0, 0.0, math.radians(30) / 2]]],
                            dtype=torch.float64)
    torch.testing.assert_close(rel, expected)
    _, parts = crit(pred, target)
    assert abs(float(parts["rel_t"]) - 2.0 / 3) < 1e-9
    assert abs(float(parts["rel_r"]) - math.radians(15) / 3) < 1e-9
    # the difference mode would see the world-frame offset (0, 2, 0) and 15 degrees
    diff = MapNetCriterion().relative_poses(pred.float())
    torch.testing.assert_close(diff[0, 0, :3], torch.tensor([0.0, 2.0, 0.0]))


def test_geometric_loss_has_finite_gradients_at_zero_error():
    crit = MapNetCriterion(relative="geometric")
    target = torch.zeros(2, 3, 6)
    pred = torch.zeros(2, 3, 6, requires_grad=True)
    loss, _ = crit(pred, target)
    loss.backward()
    assert torch.isfinite(pred.grad).all()
    assert torch.isfinite(crit.rel_gamma.grad)


def test_param_groups():
    model = PoseNet(backbone="resnet18", feat_channels=32)
    crit = MapNetCriterion()
    groups = param_groups(model, crit)
    by_name = {g["name"]: g for g in groups}
    assert set(by_name) == {"backbone", "head", "loss"}
    assert by_name["backbone"]["lr"] == 1e-4 and by_name["backbone"]["weight_decay"] == 5e-4
    assert by_name["head"]["lr"] == 1e-3 and by_name["head"]["weight_decay"] == 5e-4
    assert by_name["loss"]["weight_decay"] == 0.0
    loss_ids = {id(p) for p in by_name["loss"]["params"]}
    assert loss_ids == {id(crit.beta), id(crit.gamma), id(crit.rel_beta), id(crit.rel_gamma)}
    head_ids = {id(p) for p in by_name["head"]["params"]}
    assert head_ids == {id(p) for m in (model.fc, model.fc_t, model.fc_r) for p in m.parameters()}
    # every parameter exactly once
    all_ids = [id(p) for g in groups for p in g["params"]]
    assert len(all_ids) == len(set(all_ids))
    assert len(all_ids) == len(list(model.parameters())) + 4
    torch.optim.Adam(groups)

    # the tuple wrapper and a DataParallel wrapper find the inner backbone
    mapnet = ORGMapNet(backbone="resnet18", conv_channels=8, image_channels=8, hidden_channels=8,
                       org=dict(channels=[8], fuse_channels=8, out_channels=8))
    for wrapped in (mapnet, torch.nn.DataParallel(mapnet)):
        by_name = {g["name"]: g for g in param_groups(wrapped)}
        assert {id(p) for p in by_name["backbone"]["params"]} == \
            {id(p) for p in mapnet.model.image_branch.trunk.parameters()}
        assert "loss" not in by_name

    # frozen weights and a model without a backbone
    groups = param_groups(ORGOnly(org=dict(layers=1, fuse_channels=16, out_channels=16),
                                  hidden_channels=8),
                          PoseNetCriterion(learn_beta=False), backbone_lr=0.0, lr=0.1)
    assert [g["name"] for g in groups] == ["head", "loss"]
    assert groups[1]["params"] and len(groups[1]["params"]) == 1 and groups[1]["lr"] == 0.1
    with pytest.raises(ValueError, match="weight_decay"):
        param_groups(model, crit, weight_decay=-1)
