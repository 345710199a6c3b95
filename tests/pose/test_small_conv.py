"""SmallOutputConv2d: the stock convolution's values and gradients, its weight
gradient as one GEMM only where the output is small."""
import copy

import pytest
import torch
import torch.nn.functional as F

from org_pyg.pose.models import PoseNet, ResNetTrunk
from org_pyg.pose.small_conv import (MAX_OUTPUT_POSITIONS, SmallOutputConv2d,
                                     gemm_weight_grad, use_small_output_convs)


def _pair(conv_kwargs, shape, seed=0):
    torch.manual_seed(seed)
    stock = torch.nn.Conv2d(**conv_kwargs)
    small = use_small_output_convs(copy.deepcopy(stock))
    assert type(small) is SmallOutputConv2d
    return stock, small, torch.randn(shape)


@pytest.mark.parametrize("kwargs,shape", [
    (dict(in_channels=8, out_channels=16, kernel_size=3, padding=1, bias=False), (4, 8, 2, 3)),
    (dict(in_channels=8, out_channels=16, kernel_size=3, stride=2, padding=1, bias=False),
     (3, 8, 4, 6)),
    (dict(in_channels=8, out_channels=12, kernel_size=1, stride=2, bias=False), (2, 8, 5, 5)),
    (dict(in_channels=4, out_channels=6, kernel_size=(3, 2), padding=(2, 1), dilation=2,
          bias=False), (2, 4, 3, 3)),
])
def test_values_and_gradients_equal_the_stock_convolution(kwargs, shape):
    stock, small, x = _pair(kwargs, shape)
    assert small._gemm_weight_grad(x)  # the GEMM path is the one under test
    xs, xf = x.clone().requires_grad_(), x.clone().requires_grad_()
    out_s, out_f = stock(xs), small(xf)
    assert torch.equal(out_s, out_f)  # the forward is the stock kernel's
    g = torch.randn_like(out_s)
    out_s.backward(g)
    out_f.backward(g)
    torch.testing.assert_close(xf.grad, xs.grad)
    torch.testing.assert_close(small.weight.grad, stock.weight.grad, rtol=1e-5, atol=1e-5)


def test_weight_gradient_without_an_input_gradient():
    stock, small, x = _pair(dict(in_channels=3, out_channels=5, kernel_size=3, padding=1,
                                 bias=False), (2, 3, 2, 2))
    stock(x).square().sum().backward()
    small(x).square().sum().backward()
    torch.testing.assert_close(small.weight.grad, stock.weight.grad, rtol=1e-5, atol=1e-5)


def test_gemm_weight_grad_matches_autograd():
    x, w = torch.randn(3, 4, 3, 4), torch.randn(7, 4, 3, 3, requires_grad=True)
    g = torch.randn(3, 7, 2, 2)
    F.conv2d(x, w, None, 2, 1).backward(g)
    torch.testing.assert_close(gemm_weight_grad(x, g, w.shape, (2, 2), (1, 1), (1, 1)),
                               w.grad, rtol=1e-5, atol=1e-5)


def test_stock_path_where_the_output_is_large_or_the_gemm_does_not_apply():
    conv = use_small_output_convs(torch.nn.Conv2d(4, 4, 3, padding=1, bias=False))
    small, large = torch.randn(2, 4, 3, 4), torch.randn(2, 4, 4, 4)
    assert 3 * 4 <= MAX_OUTPUT_POSITIONS < 4 * 4
    assert conv._gemm_weight_grad(small) and not conv._gemm_weight_grad(large)
    with torch.no_grad():
        assert not conv._gemm_weight_grad(small)
    assert not conv._gemm_weight_grad(small.double())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert not conv._gemm_weight_grad(small)
    conv.weight.requires_grad_(False)
    assert not conv._gemm_weight_grad(small)
    biased = use_small_output_convs(torch.nn.Conv2d(4, 4, 3, padding=1))
    grouped = use_small_output_convs(torch.nn.Conv2d(4, 4, 3, padding=1, groups=2, bias=False))
    assert not biased._gemm_weight_grad(small) and not grouped._gemm_weight_grad(small)


def test_the_trunk_uses_it_with_an_unchanged_state_dict():
    torch.manual_seed(0)
    trunk = ResNetTrunk("resnet18")
    convs = [m for m in trunk.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(type(m) is SmallOutputConv2d for m in convs)
    stock = torchvision_resnet18_state()
    assert set(trunk.state_dict()) == {k for k in stock if not k.startswith("fc.")}


def torchvision_resnet18_state():
    import torchvision

    return torchvision.models.resnet18(weights=None).state_dict()


def test_posenet_trains_to_the_stock_convolutions_gradients():
    """A PoseNet at 64 px (layer4 at 2 x 3: the GEMM path) gets the gradients that
    stock convolutions give it, to float32 rounding."""
    torch.manual_seed(0)
    model = PoseNet(backbone="resnet18").train()
    stock = use_small_output_convs(copy.deepcopy(model), enabled=False)
    assert not any(type(m) is SmallOutputConv2d for m in stock.modules())
    assert any(type(m) is torch.nn.Conv2d for m in stock.modules())
    x = torch.rand(4, 3, 64, 85)
    for net in (model, stock):
        torch.manual_seed(1)  # the same dropout masks
        net(x).square().sum().backward()
    for (name, p), q in zip(model.named_parameters(), stock.parameters()):
        err = float((p.grad - q.grad).norm() / q.grad.norm())
        assert err < 1e-4, (name, err)  # summation order only
