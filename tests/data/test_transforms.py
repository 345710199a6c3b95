import numpy as np
import pytest
import torch
from torch_geometric.data import Batch

from org_pyg.data import Detections
from org_pyg.data.transforms import (BoxJitter, FalseDetections, FilterClasses, KeepRatio,
                                     MaxObjects, select_nodes)

NAMES = ["car", "building", "person", "bench", "building"]


def graph(names=NAMES):
    n = len(names)
    ids = {"car": 2, "building": 10, "person": 0, "bench": 13}
    boxes = np.array([[0.1 * (i + 1), 0.5, 0.05 * (i + 1), 0.1] for i in range(n)], np.float32)
    scores = np.array([0.9, 0.2, 0.6, 0.4, 0.8][:n], np.float32)
    return Detections(boxes.reshape(-1, 4), [ids[c] for c in names], scores, list(names),
                      (640, 480)).to_data()


def assert_consistent(data):
    """Each node's class name, id, box and score still belong together."""
    ids = {"car": 2, "building": 10, "person": 0, "bench": 13}
    assert data.x.shape[0] == data.num_nodes == len(data.class_names) == data.score.shape[0]
    for row, name, score in zip(data.x.tolist(), data.class_names, data.score.tolist()):
        i = int(round(row[0] / 0.1)) - 1      # which original node this is
        assert ids[name] == row[4] and name == NAMES[i]
        assert score == pytest.approx([0.9, 0.2, 0.6, 0.4, 0.8][i])
    assert data.image_size == (640, 480)


def test_select_nodes_keeps_image_size_with_two_nodes():
    d = graph()
    out = select_nodes(d, torch.tensor([3, 1]))
    assert out.image_size == (640, 480) and out.class_names == ["bench", "building"]
    assert out.num_nodes == 2
    assert_consistent(out)


def test_select_nodes_edges():
    d = graph()
    d.edge_index = torch.tensor([[0, 1, 3, 4], [1, 3, 4, 0]])
    d.edge_attr = torch.tensor([[0.], [1.], [2.], [3.]])
    out = select_nodes(d, torch.tensor([1, 3, 4]))
    assert out.edge_index.tolist() == [[0, 1], [1, 2]]
    assert out.edge_attr.flatten().tolist() == [1.0, 2.0]


def test_filter_drop_by_name():
    out = FilterClasses(drop=["car", "person"])(graph())
    assert out.class_names == ["building", "bench", "building"]
    assert_consistent(out)


def test_filter_keep_by_id_and_mixed():
    out = FilterClasses(keep=[10])(graph())
    assert out.class_names == ["building", "building"]
    out = FilterClasses(keep=["bench", 10], drop=[np.int64(13)])(graph())
    assert out.class_names == ["building", "building"]
    assert_consistent(out)


def test_filter_does_not_touch_input_and_handles_empty():
    d = graph()
    FilterClasses(drop=["car"])(d)
    assert d.num_nodes == 5 and len(d.class_names) == 5
    empty = Detections.empty((640, 480)).to_data()
    out = FilterClasses(keep=["car"])(empty)
    assert out.num_nodes == 0 and out.x.shape == (0, 5)
    with pytest.raises(ValueError, match="keep= or drop="):
        FilterClasses()
    with pytest.raises(ValueError, match="1.5"):
        FilterClasses(drop=[1.5])


@pytest.mark.parametrize("p, n, k", [(0.5, 5, 3), (0.5, 3, 2), (0.5, 1, 1), (0.2, 5, 1),
                                     (0.1, 4, 0), (0.3, 5, 2), (0.7, 5, 4), (1.0, 5, 5), (0.0, 5, 0), (0.5, 0, 0)])
def test_keep_ratio_counts(p, n, k):
    assert KeepRatio(p).num_kept(n) == k
    d = graph(NAMES[:n]) if n else Detections.empty((640, 480)).to_data()
    out = KeepRatio(p, seed=0)(d)
    assert out.num_nodes == k and len(out.class_names) == k
    if k:
        assert_consistent(out)
        # original order kept
        assert out.x[:, 0].tolist() == sorted(out.x[:, 0].tolist())


def test_keep_ratio_reproducible_and_random():
    def draws(seed):
        t = KeepRatio(0.4, seed=seed)
        return [tuple(t(graph()).class_names) for _ in range(20)]
    assert draws(3) == draws(3)
    assert len(set(draws(3))) > 1          # successive calls differ
    assert draws(3) != draws(4)
    with pytest.raises(ValueError, match="p must be"):
        KeepRatio(1.5)


def test_keep_ratio_drawn_per_graph_between_low_and_p():
    t = KeepRatio(1.0, seed=0, low=0.4)
    counts = [t(graph()).num_nodes for _ in range(200)]
    assert set(counts) == {2, 3, 4, 5}  # floor(f * 5 + 0.5) for f in [0.4, 1]
    assert 3.0 < np.mean(counts) < 4.0  # 0.7 * 5 on average
    for _ in range(20):
        assert_consistent(t(graph()))
    assert KeepRatio(0.6, low=0.6, seed=0)(graph()).num_nodes == 3  # low = p: the fixed p
    assert KeepRatio(1.0, low=0.0, seed=0)(Detections.empty((8, 8)).to_data()).num_nodes == 0
    assert "low=0.4" in repr(t)
    with pytest.raises(ValueError, match="low must be"):
        KeepRatio(0.5, low=0.7)


def test_max_objects_area_and_score():
    out = MaxObjects(2)(graph())           # widths grow with index, heights equal
    assert out.class_names == ["bench", "building"] and out.x[:, 0].tolist() == pytest.approx([0.4, 0.5])
    out = MaxObjects(2, by="score")(graph())
    assert out.class_names == ["car", "building"]
    assert out.score.tolist() == pytest.approx([0.9, 0.8])
    assert_consistent(out)
    assert MaxObjects(10)(graph()).num_nodes == 5
    assert MaxObjects(0)(graph()).num_nodes == 0
    assert MaxObjects(3)(Detections.empty((640, 480)).to_data()).num_nodes == 0
    d = graph()
    del d.score
    with pytest.raises(ValueError, match="score"):
        MaxObjects(1, by="score")(d)


def test_box_jitter_effect_and_reproducibility():
    d = graph()
    a = BoxJitter(0.01, seed=1)(d)
    b = BoxJitter(0.01, seed=1)(d)
    torch.testing.assert_close(a.x, b.x)
    diff = a.x[:, :4] - d.x[:, :4]
    assert 0 < diff.abs().max() < 0.06
    assert torch.equal(a.x[:, 4], d.x[:, 4]) and a.class_names == d.class_names
    assert torch.equal(a.score, d.score)
    assert not torch.equal(BoxJitter(0.01, seed=2)(d).x, a.x)
    assert torch.equal(BoxJitter(0.0)(d).x, d.x)
    # large noise: boxes stay inside the image with non-negative sizes
    big = BoxJitter(2.0, seed=0)(d).x
    assert (big[:, 2:4] >= 0).all()
    assert (big[:, 0] - big[:, 2] / 2 >= -1e-6).all() and (big[:, 0] + big[:, 2] / 2 <= 1 + 1e-6).all()
    # relative noise scales with box size
    rel = BoxJitter(0.1, relative=True, seed=0)(d)
    ratio = (rel.x[:, 2] - d.x[:, 2]).abs() / d.x[:, 2]
    assert (ratio < 0.5).all()
    assert BoxJitter(0.1, seed=0)(Detections.empty((8, 8)).to_data()).num_nodes == 0


def test_false_detections_add_moved_and_confused_copies():
    d = graph()
    ids = {"car": 2, "building": 10, "person": 0, "bench": 13}
    kinds = {"moved": 0, "confused": 0}
    added = []
    for seed in range(40):
        out = FalseDetections(0.5, seed=seed)(d)
        n, m = d.num_nodes, out.num_nodes - d.num_nodes
        added.append(m)
        assert m in (2, 3)  # floor(0.5 * 5 + u)
        assert torch.equal(out.x[:n], d.x) and out.class_names[:n] == d.class_names
        assert out.x.shape[0] == len(out.class_names) == out.score.shape[0] == out.num_nodes
        assert out.image_size == (640, 480)
        for row, name, score in zip(out.x[n:].tolist(), out.class_names[n:], out.score[n:].tolist()):
            assert ids[name] == row[4]  # class id and name move together
            assert any(score == pytest.approx(v) for v in d.score.tolist())  # a copy's score
            src = [i for i, r in enumerate(d.x.tolist()) if r[2:4] == pytest.approx(row[2:4])]
            assert src, "a false detection keeps the size of a box of the frame"
            if row[:2] == pytest.approx(d.x[src[0], :2].tolist()):
                assert row[4] != d.x[src[0], 4]  # same box, another class of the frame
                kinds["confused"] += 1
            else:
                assert d.x[src, 4].tolist().count(row[4])  # moved, class kept
                kinds["moved"] += 1
            half = row[2] / 2, row[3] / 2
            assert half[0] - 1e-6 <= row[0] <= 1 - half[0] + 1e-6
            assert half[1] - 1e-6 <= row[1] <= 1 - half[1] + 1e-6
    assert kinds["moved"] > 10 and kinds["confused"] > 10
    assert np.mean(added) == pytest.approx(2.5, abs=0.25)
    # reproducible with a seed, input untouched, identity at 0 and on empty graphs
    a, b = FalseDetections(0.5, seed=3)(d), FalseDetections(0.5, seed=3)(d)
    assert torch.equal(a.x, b.x) and a.class_names == b.class_names
    assert d.num_nodes == 5 and d.x.shape[0] == 5 and len(d.class_names) == 5
    assert torch.equal(FalseDetections(0.0)(d).x, d.x)
    assert FalseDetections(1.0, seed=0)(Detections.empty((8, 8)).to_data()).num_nodes == 0
    with pytest.raises(ValueError, match="ratio"):
        FalseDetections(-0.1)
    with pytest.raises(ValueError, match="finite"):
        FalseDetections(float("inf"))


def test_false_detections_of_a_one_class_graph_are_moved_boxes():
    d = graph(["building", "building"])
    out = FalseDetections(2.0, seed=0)(d)
    assert out.num_nodes == 6 and out.class_names == ["building"] * 6
    assert not torch.equal(out.x[2:, :2], d.x[[0, 0, 0, 0], :2])


def test_false_detections_with_low_scores():
    """``score="low"``: each false detection scores between its graph's lowest and
    median scores (not a copy's), the real nodes keep theirs; without scores it
    is an error naming the attribute."""
    d = graph()  # scores 0.9, 0.2, 0.6, 0.4, 0.8: lowest 0.2, median 0.6
    new = []
    for seed in range(20):
        out = FalseDetections(1.0, score="low", seed=seed)(d)
        assert out.x.shape[0] == len(out.class_names) == out.score.shape[0] == 10
        assert torch.equal(out.score[:5], d.score)
        new += out.score[5:].tolist()
    assert len(new) == 100 and min(new) >= 0.2 - 1e-6 and max(new) <= 0.6 + 1e-6
    assert np.std(new) > 0.05  # drawn, not one value
    # an even count: the median is the mean of the middle two (0.4 and 0.6)
    four = select_nodes(d, torch.tensor([0, 1, 2, 3]))  # scores 0.9, 0.2, 0.6, 0.4
    drawn = torch.cat([FalseDetections(2.0, score="low", seed=s)(four).score[4:]
                       for s in range(10)])
    assert drawn.min() >= 0.2 - 1e-6 and 0.45 < drawn.max() <= 0.5 + 1e-6
    same = FalseDetections(1.0, score="low", seed=4)(d)
    assert torch.equal(same.x, FalseDetections(1.0, seed=4)(d).x)  # only the score differs
    no_score = graph()
    del no_score.score
    with pytest.raises(ValueError, match="data.score"):
        FalseDetections(1.0, score="low", seed=0)(no_score)
    with pytest.raises(ValueError, match="score must be one of"):
        FalseDetections(1.0, score="lowest")


def test_drop_low_scores_drops_the_weakest_detections():
    """DropLowScores keeps the highest-scoring nodes, in their order, each graph its
    own drawn fraction; graphs without scores and empty graphs pass unchanged."""
    from org_pyg.data import DropLowScores

    drop = DropLowScores(1.0, seed=0)
    counts = set()
    for _ in range(50):
        out = drop(graph())
        assert_consistent(out)
        k = out.num_nodes
        counts.add(k)
        # the k kept are the k best of scores 0.9, 0.2, 0.6, 0.4, 0.8
        assert sorted(out.score.tolist(), reverse=True) == \
            pytest.approx([0.9, 0.8, 0.6, 0.4, 0.2][:k])
        assert out.x[:, 0].tolist() == sorted(out.x[:, 0].tolist())  # original order
    assert len(counts) >= 4 and max(counts) == 5  # fractions differ from graph to graph
    assert all(DropLowScores(0.4, seed=s)(graph()).num_nodes >= 3 for s in range(30))
    assert DropLowScores(0.0)(graph()).num_nodes == 5
    no_score = graph()
    del no_score.score
    assert DropLowScores(1.0, seed=0)(no_score).num_nodes == 5
    empty = FilterClasses(keep=["x"])(graph())
    assert DropLowScores(1.0, seed=0)(empty).num_nodes == 0
    with pytest.raises(ValueError, match="max_fraction"):
        DropLowScores(1.5)


def test_false_detections_in_the_training_graphs():
    """``augment.false_ratio`` and ``augment.keep_ratio_min`` reach the training
    split's graphs only."""
    from org_pyg.train.builders import graph_transform
    from org_pyg.train.config import load_config

    cfg = load_config(None, ["augment.false_ratio=0.3", "augment.keep_ratio=0.8"])
    train = graph_transform(cfg, train=True)
    assert [type(t).__name__ for t in train.transforms] == ["KeepRatio", "FalseDetections"]
    assert train.transforms[1].ratio == 0.3 and train.transforms[0].low is None
    assert train.transforms[1].score == "copy"
    low_score = graph_transform(load_config(None, ["augment.false_ratio=0.3",
                                                   "augment.false_score=low"]), train=True)
    assert isinstance(low_score, FalseDetections) and low_score.score == "low"
    # augment.keep_ratio_min draws the kept fraction per frame
    keep = graph_transform(load_config(None, ["augment.keep_ratio_min=0.5"]), train=True)
    assert isinstance(keep, KeepRatio) and (keep.low, keep.p) == (0.5, 1.0)
    # augment.score_drop drops the weakest detections first
    low = graph_transform(load_config(None, ["augment.score_drop=0.5",
                                             "augment.keep_ratio=0.8"]), train=True)
    assert [type(t).__name__ for t in low.transforms] == ["DropLowScores", "KeepRatio"]
    assert low.transforms[0].max_fraction == 0.5
    assert graph_transform(cfg, train=False) is None
    assert graph_transform(load_config(None, []), train=True) is None


def test_transforms_in_batch():
    graphs = [KeepRatio(0.5, seed=0)(graph()), FilterClasses(keep=["x"])(graph())]
    batch = Batch.from_data_list(graphs)
    assert batch.num_graphs == 2 and batch.x.shape[0] == 3
    assert batch.class_names[1] == []


def test_transforms_on_device(device):
    d = graph().to(device)
    out = FilterClasses(drop=["car", 13])(d)
    assert out.x.device.type == device.type and out.class_names == ["building", "person", "building"]
    out = MaxObjects(2, by="score")(KeepRatio(1.0)(d))
    assert out.score.device.type == device.type and out.class_names == ["car", "building"]
    j = BoxJitter(0.01, seed=0)(d)
    assert j.x.device.type == device.type
    f = FalseDetections(1.0, seed=0)(d)
    assert f.x.device.type == device.type and f.num_nodes == 10
    torch.testing.assert_close(j.x.cpu(), BoxJitter(0.01, seed=0)(graph()).x)


def test_pixel_boxes_scales_by_the_image_size():
    from torch_geometric.data import Data

    from org_pyg.data.transforms import PixelBoxes

    x = torch.tensor([[0.5, 0.25, 0.1, 0.2, 3.0]])
    out = PixelBoxes()(Data(x=x, image_size=(80, 60), num_nodes=1))
    assert torch.allclose(out.x, torch.tensor([[40.0, 15.0, 8.0, 12.0, 3.0]]))
    assert x[0, 0] == 0.5  # input untouched
    d = graph()
    out = PixelBoxes()(d)
    assert torch.allclose(out.x[:, :4], d.x[:, :4] * torch.tensor([640.0, 480, 640, 480]))
    assert torch.equal(out.x[:, 4], d.x[:, 4]) and out.class_names == d.class_names
    assert out.image_size == (640, 480)
    # one type: image_size is a (width, height) tuple; a [1, 2] row is not accepted
    with pytest.raises(ValueError, match="image_size"):
        PixelBoxes()(Data(x=x, image_size=torch.tensor([[80, 60]]), num_nodes=1))
    empty = Data(x=torch.zeros(0, 5), image_size=(80, 60), num_nodes=0)
    assert PixelBoxes()(empty).x.shape == (0, 5)
    with pytest.raises(ValueError, match="image_size"):
        PixelBoxes()(Data(x=x, image_size=torch.tensor([[80, 60], [80, 60]]), num_nodes=1))
    with pytest.raises(ValueError, match="image_size"):
        PixelBoxes()(Data(x=x, num_nodes=1))
    with pytest.raises(ValueError, match="image_size"):
        PixelBoxes()(Data(x=x, image_size=(0, 60), num_nodes=1))
