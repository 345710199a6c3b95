"""Photometric augmentation: shapes, ranges, the effect of each part, determinism
under torch's seed, and bad arguments."""
import pytest
import torch

from org_pyg.data.image_transforms import (ColorCast, GaussianNoise, PhotometricAugment,
                                           RandomBlur)


def _image(seed=0):
    g = torch.Generator().manual_seed(seed)
    img = torch.rand(3, 24, 32, generator=g)
    img[:, :, 16:] = 0.9  # an edge, so blur has something to smooth
    img[:, :, :16] = 0.1
    return img


def test_blur_smooths_an_edge_and_keeps_the_mean():
    img = _image()
    torch.manual_seed(0)
    out = RandomBlur(3.0, p=1.0)(img)
    assert out.shape == img.shape
    jump = lambda x: (x[:, :, 16] - x[:, :, 15]).abs().mean()  # noqa: E731
    assert jump(out) < 0.5 * jump(img)
    assert torch.allclose(out.mean(), img.mean(), atol=0.02)


def test_blur_with_p_zero_is_identity():
    img = _image()
    assert torch.equal(RandomBlur(3.0, p=0.0)(img), img)


def test_noise_changes_pixels_within_range():
    img = _image()
    torch.manual_seed(1)
    out = GaussianNoise(0.2)(img)
    assert out.min() >= 0 and out.max() <= 1
    assert (out - img).abs().mean() > 1e-3


def test_color_cast_scales_each_channel_by_its_own_gain():
    img = _image() * 0.5 + 0.2  # no pixel clamped
    torch.manual_seed(2)
    out = ColorCast(0.3)(img)
    gain = (out / img).flatten(1)
    # one gain per channel, the same at every pixel, within [0.7, 1.3]
    assert torch.allclose(gain, gain[:, :1].expand_as(gain), atol=1e-5)
    g = gain[:, 0]
    assert ((g >= 0.7 - 1e-6) & (g <= 1.3 + 1e-6)).all()
    assert g.max() - g.min() > 1e-3  # the channels' ratios change: a cast, not a gain
    assert torch.equal(ColorCast(0.0)(img), img)
    torch.manual_seed(2)
    assert not PhotometricAugment(color_cast=0.3).is_identity
    assert torch.allclose(PhotometricAugment(color_cast=0.3)(img), out)


def test_photometric_augment_is_reproducible_and_in_range():
    img = _image()
    aug = PhotometricAugment(color_jitter=0.5, hue=0.05, blur=2.0, noise=0.05)
    torch.manual_seed(3)
    a = aug(img)
    torch.manual_seed(3)
    b = aug(img)
    assert torch.equal(a, b)
    assert a.shape == img.shape and a.min() >= 0 and a.max() <= 1
    assert not torch.allclose(a, img)
    assert PhotometricAugment().is_identity and not aug.is_identity
    assert torch.equal(PhotometricAugment()(img), img)


@pytest.mark.parametrize("make", [lambda: RandomBlur(-1), lambda: RandomBlur(1, p=2),
                                  lambda: GaussianNoise(-0.1), lambda: ColorCast(-0.1),
                                  lambda: ColorCast(1.0),
                                  # a negative part of the recipe is refused, not taken as off
                                  lambda: PhotometricAugment(color_cast=-0.1),
                                  lambda: PhotometricAugment(blur=-1),
                                  lambda: PhotometricAugment(noise=-0.1),
                                  lambda: PhotometricAugment(color_jitter=-0.5)])
def test_bad_arguments(make):
    with pytest.raises(ValueError):
        make()


def test_rejects_non_images():
    with pytest.raises(ValueError, match=r"\[3, H, W\]"):
        GaussianNoise(0.1)(torch.rand(1, 8, 8))
