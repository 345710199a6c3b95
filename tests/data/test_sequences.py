import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from org_pyg.data import Detections
from org_pyg.data.records import Frame
from org_pyg.data.sequences import TupleDataset, collate_tuples, sequence_positions, tuple_indices

SEQS = ["seq-01"] * 25 + ["seq-02"] * 5 + ["seq-03"]


def test_fixed_skip_values():
    t = tuple_indices(SEQS, steps=3, skip=10)
    assert t.shape == (31, 3) and t.dtype == np.int64
    assert t[12].tolist() == [2, 12, 22]
    assert t[0].tolist() == [0, 0, 10]          # clipped at the start
    assert t[3].tolist() == [0, 3, 13]
    assert t[20].tolist() == [10, 20, 24]       # clipped at the end of seq-01
    assert t[24].tolist() == [14, 24, 24]
    # seq-02 (frames 25..29) is shorter than the skip: all clipped inside it
    assert t[25].tolist() == [25, 25, 29]
    assert t[27].tolist() == [25, 27, 29]
    assert t[30].tolist() == [30, 30, 30]       # one-frame sequence
    assert (t[:, 1] == np.arange(31)).all()


def test_never_crosses_a_sequence():
    for steps, skip in [(3, 10), (5, 2), (2, 7), (4, (1, 12))]:
        t = tuple_indices(SEQS, steps=steps, skip=skip, seed=0)
        seqs = np.array(SEQS)
        assert (seqs[t] == seqs[:, None]).all()
        assert (np.diff(t, axis=1) >= 0).all()


def test_even_steps_and_steps_one():
    assert tuple_indices(SEQS, steps=2, skip=3)[12].tolist() == [9, 12]
    assert tuple_indices(SEQS, steps=4, skip=2)[12].tolist() == [8, 10, 12, 14]
    assert tuple_indices(SEQS, steps=1, skip=10)[:, 0].tolist() == list(range(31))


def test_non_contiguous_sequences():
    ids = ["a", "b", "a", "b", "a", "b", "a"]
    seq, pos, members = sequence_positions(ids)
    assert seq.tolist() == [0, 1, 0, 1, 0, 1, 0] and pos.tolist() == [0, 0, 1, 1, 2, 2, 3]
    t = tuple_indices(ids, steps=3, skip=1)
    assert t[4].tolist() == [2, 4, 6]      # neighbours within "a"
    assert t[3].tolist() == [1, 3, 5]
    assert t[5].tolist() == [3, 5, 5]


def test_variable_skip_range_and_seed():
    a = tuple_indices(SEQS[:25], steps=3, skip=(2, 5), seed=1)
    b = tuple_indices(SEQS[:25], steps=3, skip=(2, 5), seed=1)
    c = tuple_indices(SEQS[:25], steps=3, skip=(2, 5), seed=2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    inner = a[6:19]                         # away from the ends, nothing is clipped
    gaps = np.diff(inner, axis=1)
    assert gaps.min() >= 2 and gaps.max() <= 5 and len(np.unique(gaps)) > 1
    v = tuple_indices(SEQS[:25], steps=3, skip=4, variable_skip=True, seed=0)
    g = np.diff(v[5:20], axis=1)
    assert g.min() >= 1 and g.max() <= 4
    with pytest.raises(ValueError, match="skip"):
        tuple_indices(SEQS, skip=(5, 2))
    with pytest.raises(ValueError, match="steps"):
        tuple_indices(SEQS, steps=0)


class Frames(torch.utils.data.Dataset):
    """(image [3, 4, 6], pose [6], graph) with the frame index written into all three."""

    def __init__(self, sequences):
        self.sequences = sequences

    def __len__(self):
        return len(self.sequences)

    def __getitem__(self, i):
        image = torch.full((3, 4, 6), float(i))
        pose = torch.arange(6.0) + 100 * i
        n = i % 3
        det = Detections(np.full((n, 4), 0.5), [i] * n, [1.0] * n, [f"c{i}"] * n, (6, 4))
        return Frame(image, det.to_data(), pose)


def test_tuple_dataset_items():
    ds = TupleDataset(Frames(SEQS), steps=3, skip=10)
    assert len(ds) == 31
    images, graphs, poses = ds[20]
    assert images.shape == (3, 3, 4, 6) and poses.shape == (3, 6) and len(graphs) == 3
    assert images[:, 0, 0, 0].tolist() == [10, 20, 24]
    assert poses[:, 0].tolist() == [1000, 2000, 2400]
    assert [g.num_nodes for g in graphs] == [1, 2, 0]
    assert graphs[0].class_names == ["c10"]
    assert ds[-1][0][:, 0, 0, 0].tolist() == [30, 30, 30]
    with pytest.raises(IndexError):
        ds[31]


def test_collate_row_major():
    ds = TupleDataset(Frames(SEQS), steps=3, skip=10)
    loader = DataLoader(ds, batch_size=2, collate_fn=collate_tuples)
    images, graphs, poses = next(iter(loader))
    assert images.shape == (2, 3, 3, 4, 6) and poses.shape == (2, 3, 6)
    assert graphs.num_graphs == 6
    frames = [0, 0, 10, 0, 1, 11]              # tuples of frames 0 and 1
    assert images[:, :, 0, 0, 0].flatten().tolist() == frames
    assert [g.num_nodes for g in graphs.to_data_list()] == [f % 3 for f in frames]
    # graph b*S + s is frame s of tuple b
    for k, f in enumerate(frames):
        nodes = graphs.x[graphs.batch == k]
        assert (nodes[:, 4] == f).all()


def test_tuple_dataset_variable_skip_reproducible():
    a = TupleDataset(Frames(SEQS), skip=(1, 6), seed=3)
    b = TupleDataset(Frames(SEQS), skip=(1, 6), seed=3)
    assert [a.indices(i).tolist() for i in range(31)] == [b.indices(i).tolist() for i in range(31)]
    # order of access does not matter
    assert a.indices(12).tolist() == TupleDataset(Frames(SEQS), skip=(1, 6), seed=3).indices(12).tolist()
    first = [a.indices(i).tolist() for i in range(31)]
    a.set_epoch(1)
    assert [a.indices(i).tolist() for i in range(31)] != first
    seqs = np.array(SEQS)
    for i in range(31):
        assert (seqs[a.indices(i)] == seqs[i]).all()


def test_tuple_dataset_needs_sequences():
    class NoSeq(torch.utils.data.Dataset):
        def __len__(self):
            return 3

    with pytest.raises(ValueError, match="sequences"):
        TupleDataset(NoSeq())
    ds = TupleDataset(Frames(["x"] * 3), sequences=["a", "a", "b"], skip=1)
    assert ds.tuples.tolist() == [[0, 0, 1], [0, 1, 1], [2, 2, 2]]
    with pytest.raises(ValueError, match="3 frames"):
        TupleDataset(Frames(["x"] * 3), sequences=["a"])
