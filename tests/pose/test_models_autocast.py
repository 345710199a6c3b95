"""Every pose model trains one step and evaluates under bf16 autocast on the CPU
(fp16 and bf16 on CUDA): finite loss, float32 parameters and BatchNorm buffers,
outputs close to the float32 ones."""
import copy

import pytest
import torch

from org_pyg.pose import (MapNet, MapNetCriterion, ORGMapNet, ORGOnly, ORGPoseNet, PoseNet,
                          PoseNetCriterion)
from tests.pose.test_models import graphs

_NO_CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
CASES = [
    pytest.param("cpu", torch.bfloat16, id="cpu-bf16"),
    pytest.param("cuda", torch.float16, id="cuda-fp16", marks=[pytest.mark.cuda, _NO_CUDA]),
    pytest.param("cuda", torch.bfloat16, id="cuda-bf16", marks=[pytest.mark.cuda, _NO_CUDA]),
]
GRAPH = dict(org=dict(channels=[16, 16], fuse_channels=32, out_channels=32, k=3),
             hidden_channels=32, dropout=0.0)
IMAGE = dict(backbone="resnet18", conv_channels=32, image_channels=32)
B, S, SIZE = 4, 2, 64


def build(name):
    torch.manual_seed(0)
    if name == "posenet":
        return PoseNet(backbone="resnet18", feat_channels=32, dropout=0.0)
    if name == "mapnet":
        return MapNet(backbone="resnet18", feat_channels=32, dropout=0.0)
    if name == "orgposenet":
        return ORGPoseNet(**IMAGE, **GRAPH)
    if name == "orgmapnet":
        return ORGMapNet(**IMAGE, **GRAPH)
    return ORGOnly(**GRAPH)


def inputs(name, device):
    g = torch.Generator().manual_seed(1)
    tuples = name in ("mapnet", "orgmapnet")
    shape = (B, S, 3, SIZE, SIZE) if tuples else (B, 3, SIZE, SIZE)
    images = torch.randn(*shape, generator=g).to(device)
    sizes = [3, 0, 6, 1, 5, 4, 2, 7][: B * S if tuples else B]
    args = (images,) if name in ("posenet", "mapnet") else (images, graphs(sizes).to(device))
    target = torch.randn(*shape[:-3], 6, generator=g).to(device)
    return args, target


def criterion(name):
    return MapNetCriterion() if name in ("mapnet", "orgmapnet") else PoseNetCriterion()


def float_buffers_and_params(model):
    return {k: v for k, v in model.state_dict().items() if v.is_floating_point()}


@pytest.mark.parametrize("device,dtype", CASES)
@pytest.mark.parametrize("name", ["posenet", "mapnet", "orgposenet", "orgmapnet", "orgonly"])
def test_training_step_and_eval_under_autocast(name, device, dtype):
    model = build(name).to(device)
    ref = copy.deepcopy(model)
    crit = criterion(name).to(device)
    args, target = inputs(name, device)
    opt = torch.optim.Adam(list(model.parameters()) + list(crit.parameters()), lr=1e-4)
    before = {k: v.clone() for k, v in float_buffers_and_params(model).items()}

    model.train()
    with torch.autocast(device, dtype=dtype):
        pred = model(*args)
        loss, _ = crit(pred, target)
    assert pred.dtype == dtype  # the network really ran in low precision
    assert torch.isfinite(loss)
    opt.zero_grad()
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(g.dtype == torch.float32 and torch.isfinite(g).all() for g in grads)
    opt.step()
    after = float_buffers_and_params(model)
    for k, v in after.items():
        assert v.dtype == torch.float32, k  # parameters and BatchNorm statistics
    stats = [k for k in after if k.endswith("running_mean")]
    assert stats and all(not torch.equal(after[k], before[k]) for k in stats)
    for k, v in after.items():
        assert torch.isfinite(v).all(), k

    # evaluation: autocast outputs close to the float32 outputs of the same weights
    model.eval()
    ref.load_state_dict(model.state_dict())
    ref.eval()
    with torch.no_grad():
        with torch.autocast(device, dtype=dtype):
            low = model(*args)
        full = ref(*args)
    assert low.dtype == dtype and full.dtype == torch.float32
    assert torch.isfinite(low.float()).all()
    assert not torch.equal(low.float(), full)
    err = (low.float() - full).norm() / full.norm()
    assert err < 0.1, float(err)
