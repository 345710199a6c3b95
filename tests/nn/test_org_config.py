"""ORGConfig: one typed set of ObjectRelationGraph settings, each value checked with
the field named; the module it builds is the one the keyword arguments build; ``aggr``
beside a custom ``conv`` is an error."""
import dataclasses

import pytest
import torch
from torch_geometric.data import Batch, Data
from torch_geometric.nn import GCNConv

from org_pyg.nn import ObjectRelationGraph, ORGConfig


def batch(sizes=(5, 3, 0, 7), seed=0):
    g = torch.Generator().manual_seed(seed)
    data = []
    for n in sizes:
        x = torch.rand(n, 5, generator=g)
        x[:, 4] = torch.randint(0, 6, (n,), generator=g).float()
        data.append(Data(x=x))
    return Batch.from_data_list(data)


@pytest.mark.parametrize("field, value, match", [
    ("k", 0, r"^org\.k: expected an int >= 1, got 0$"),
    ("k", True, r"^org\.k: expected an int >= 1, got True$"),
    ("layers", -1, r"^org\.layers: expected an int >= 0 or null, got -1$"),
    ("channels", [8, 0], r"^org\.channels: expected a list of ints >= 1"),
    ("fuse_channels", 0, r"^org\.fuse_channels: expected an int >= 1"),
    ("out_channels", "big", r"^org\.out_channels: expected an int >= 1"),
    ("aggr", "min", r"^org\.aggr: expected one of \['max', 'sum', 'mean'\], got 'min'$"),
    ("dynamic", "yes", r"^org\.dynamic: expected a bool"),
    ("score_feature", 1, r"^org\.score_feature: expected a bool"),
    ("class_encoding", "words", r"^org\.class_encoding: expected one of \['scalar'"),
    ("knn_backend", "faiss", r"^org\.knn_backend: expected one of"),
    ("num_classes", 0, r"^org\.num_classes: expected an int >= 1, 'auto'"),
])
def test_a_bad_value_names_the_field(field, value, match):
    cfg = dataclasses.replace(ORGConfig(), **{field: value})
    with pytest.raises(ValueError, match=match):
        cfg.validate()
    with pytest.raises(ValueError, match=match):
        ObjectRelationGraph.from_config(cfg)
    with pytest.raises(ValueError, match=match.replace("org", "model\\.org", 1)):
        cfg.validate("model.org")


def test_class_encoding_rules():
    ORGConfig().validate()  # the defaults are valid
    with pytest.raises(ValueError, match=r"org\.num_classes: class_encoding='onehot' needs"):
        ORGConfig(class_encoding="onehot").validate()
    ORGConfig(class_encoding="onehot", num_classes="auto").validate()
    with pytest.raises(ValueError, match=r"org\.num_classes: 'auto' is resolved"):
        ObjectRelationGraph.from_config({"class_encoding": "onehot", "num_classes": "auto"})
    org = ObjectRelationGraph.from_config({"class_encoding": "onehot", "num_classes": 6})
    assert org.encoder.num_classes == 6


def test_a_mapping_is_checked_too():
    with pytest.raises(ValueError, match=r"org: unknown field 'org_layers'"):
        ORGConfig.coerce({"org_layers": 2})
    with pytest.raises(ValueError, match=r"org\.k: expected an int >= 1, got -2"):
        ObjectRelationGraph.from_config({"k": -2})
    with pytest.raises(TypeError, match="settings go in the ORGConfig"):
        ObjectRelationGraph.from_config(None, k=3)
    assert ORGConfig.coerce(None) == ORGConfig()


def test_layers_truncate_or_repeat_the_widths():
    assert ORGConfig(layers=2).relation_channels() == (64, 64)
    assert ORGConfig(layers=6).relation_channels() == (64, 64, 128, 256, 256, 256)
    assert ORGConfig(layers=0).relation_channels() == ()
    assert ORGConfig(channels=[8, 16]).relation_channels() == (8, 16)
    with pytest.raises(ValueError, match=r"org\.channels: expected at least one width"):
        ORGConfig(layers=2, channels=[]).validate()
    assert ORGConfig(layers=4).is_default() and ORGConfig(channels=(64, 64, 128, 256)).is_default()
    assert not ORGConfig(layers=3).is_default()
    assert ORGConfig(k=3, layers=2).changed() == {"k": 3, "layers": 2}


def test_the_config_builds_the_module_the_keywords_build():
    settings = dict(in_channels=5, fuse_channels=24, out_channels=12, k=3, aggr="sum",
                    dynamic=False, encoder_channels=8, class_encoding="embedding",
                    num_classes=6, loop=False, knn_backend="torch")
    torch.manual_seed(0)
    old = ObjectRelationGraph(channels=(8, 8, 16), **settings).eval()
    torch.manual_seed(0)
    new = ObjectRelationGraph.from_config(ORGConfig(layers=3, channels=[8, 8, 16, 32],
                                                    **settings)).eval()
    torch.manual_seed(0)
    also = ObjectRelationGraph(**ORGConfig(channels=[8, 8, 16], **settings).kwargs()).eval()
    assert repr(new) == repr(old) and new.channels == (8, 8, 16)
    assert (new.k, new.aggr, new.dynamic, new.loop) == (3, "sum", False, False)
    for other in (new, also):
        assert [(n, p.shape) for n, p in other.named_parameters()] == \
            [(n, p.shape) for n, p in old.named_parameters()]
        for (_, a), (_, b) in zip(other.state_dict().items(), old.state_dict().items()):
            assert torch.equal(a, b)
    g = batch()
    ref = old(g)
    assert ref.shape == (4, 12) and ref.abs().sum() > 0
    torch.testing.assert_close(new(g), ref, rtol=0, atol=0)
    torch.testing.assert_close(also(g), ref, rtol=0, atol=0)


def test_aggr_beside_a_custom_conv_is_an_error():
    def conv(i, o):
        return GCNConv(i, o)

    with pytest.raises(ValueError, match="aggr='sum' applies to the built-in"):
        ObjectRelationGraph(channels=(8,), conv=conv, aggr="sum")
    with pytest.raises(ValueError, match="aggr='max' applies to the built-in"):
        ObjectRelationGraph(channels=(8,), conv=conv, aggr="max")  # explicit, even the default
    with pytest.raises(ValueError, match=r"org\.aggr: 'mean' applies to the built-in"):
        ObjectRelationGraph.from_config(ORGConfig(aggr="mean"), conv=conv)
    org = ObjectRelationGraph.from_config(ORGConfig(channels=[8], fuse_channels=8,
                                                    out_channels=4), conv=conv)
    assert isinstance(org.convs[0], GCNConv) and org.aggr is None
    assert ObjectRelationGraph(channels=(8,)).aggr == "max"
    assert org.eval()(batch()).shape == (4, 4)
