"""Graph models on detection sets: ORGOnly against stock PyG models, same head, same budget.

Every model sees only the detected boxes of a frame of the synthetic scene (a
``DetectionPoseDataset``, no image; person and car detections removed with
``FilterClasses``, as in the demo) and predicts the camera pose through the same
head: the ORGPoseNet / ORGOnly :class:`~org_pyg.pose.PoseHead` on a pooled graph
feature of the same width. Only the graph branch differs:

* ``ORGOnly``: :class:`~org_pyg.nn.ObjectRelationGraph` (dynamic kNN graphs,
  the paper's scalar class id), at half the paper's widths as in the demo; and
  the same with a one-hot class encoding, the input the stock models get;
* ``EdgeCNN``, ``GIN``, ``GAT``: ``torch_geometric.nn.models`` on the same
  static kNN graph of the node inputs (box and one-hot class), all layers
  concatenated (``jk="cat"``) into the fused node width;
* ``DeepSets``: the same per-node stack without neighbours (a PointNet-style
  per-node MLP);
* ``sorted-box MLP``: no pooling at all; the boxes of a frame sorted by class
  and then by area (largest first), padded to a fixed count, through an MLP.

Graph and set models fuse node features to one width, pool max ‖ mean and map
that to the graph feature with a ``LinearBlock``, exactly like the ORG module.
All train with the PoseNet loss (learned weighting), Adam, the same learning
rate, weight decay, batch size and epochs, for several seeds (model
initialisation, shuffling and dropout), and are evaluated on the
appearance-shifted test split. Reference rows: the constant training-mean pose,
and the nearest training detection set (``examples/detection_graphs.py``).

Usage::

    python benchmarks/graph_leaderboard.py                       # small preset, 3 seeds
    python benchmarks/graph_leaderboard.py --write docs/benchmarks.md
    python benchmarks/graph_leaderboard.py --quick               # tiny preset, 1 epoch, 1 seed
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional

import torch
from torch import Tensor

import org_pyg  # noqa: F401  (first: silences torch_geometric's import-time warnings)
from org_pyg.data.transforms import BoxJitter, FilterClasses, KeepRatio, PixelBoxes
from org_pyg.data.datasets.synthetic import CLASS_NAMES, SyntheticScene, build_synthetic
from org_pyg.data.graph_dataset import DetectionPoseDataset
from org_pyg.nn import LinearBlock, ObjectRelationGraph, knn_graph
from org_pyg.nn.pool import global_max_pool, global_mean_pool
from org_pyg.pose import ORGOnly
from torch_geometric.transforms import Compose
from torch_geometric.nn.models import GAT, GIN, EdgeCNN

ROOT = Path(__file__).resolve().parents[1]
for _folder in (ROOT / "benchmarks", ROOT / "examples"):
    if str(_folder) not in sys.path:
        sys.path.insert(0, str(_folder))

# the example's reference rows and its training loop, so both report the same thing
from detection_graphs import errors, nearest_set, predict, train  # noqa: E402
from common import header, markers, mean_std, write_section  # noqa: E402

SECTION = "graph_leaderboard"
MARK_BEGIN, MARK_END = markers(SECTION)
NUM_CLASSES = len(CLASS_NAMES)
NODE_FEATURES = 4 + NUM_CLASSES  # cx, cy, w, h and a one-hot class


@dataclass
class Widths:
    """Widths shared by the models: ORG relation layers, hidden width of the stock
    GNN / DeepSets layers, fused node width, graph feature width, head hidden width."""

    org: tuple = (32, 32, 64, 128)
    hidden: int = 64
    layers: int = 4
    fuse: int = 256
    graph: int = 256
    head: int = 256
    slots: int = 16  # boxes kept by the sorted-box MLP
    k: int = 5
    dropout: float = 0.1


def node_inputs(x: Tensor) -> Tensor:
    """``[n, 5]`` detections (box, class id) → ``[n, 4 + C]`` box and one-hot class."""
    cls = torch.nn.functional.one_hot(x[:, 4].long().clamp(0, NUM_CLASSES - 1), NUM_CLASSES)
    return torch.cat([x[:, :4], cls.to(x.dtype)], dim=1)


class PooledBranch(torch.nn.Module):
    """Graph branch of the stock models: node features → BatchNorm + LeakyReLU at the
    fused width → max ‖ mean pool → ``LinearBlock`` to the graph width, like the ORG
    module's fuse / pool / head. Graphs without nodes give zero rows and stay out of
    the head's batch statistics (the ORG convention)."""

    def __init__(self, nodes: torch.nn.Module, uses_graph: bool, widths: Widths):
        super().__init__()
        self.nodes, self.uses_graph, self.k = nodes, uses_graph, widths.k
        self.fuse = torch.nn.Sequential(torch.nn.BatchNorm1d(widths.fuse),
                                        torch.nn.LeakyReLU(0.2))
        self.head = LinearBlock(2 * widths.fuse, widths.graph)
        self.out_channels = widths.graph

    def forward(self, data) -> Tensor:
        x, batch, num_graphs = node_inputs(data.x), data.batch, data.num_graphs
        out = x.new_zeros(num_graphs, self.out_channels)
        if x.size(0) == 0:
            return out
        if self.uses_graph:
            edge_index = knn_graph(x, self.k, batch, loop=False)
            h = self.nodes(x, edge_index)
        else:
            h = self.nodes(x)
        h = self.fuse(h)
        pooled = torch.cat([global_max_pool(h, batch, num_graphs),
                            global_mean_pool(h, batch, num_graphs)], dim=-1)
        nonempty = torch.bincount(batch, minlength=num_graphs) > 0
        out[nonempty] = self.head(pooled[nonempty])
        return out


class DeepSetsNodes(torch.nn.Module):
    """Per-node MLP with the stock GNNs' depth and widths, layers concatenated and
    projected to the fused width (the ``jk="cat"`` read-out without neighbours)."""

    def __init__(self, widths: Widths):
        super().__init__()
        dims = [NODE_FEATURES] + [widths.hidden] * widths.layers
        self.layers = torch.nn.ModuleList(LinearBlock(i, o) for i, o in zip(dims[:-1], dims[1:]))
        self.lin = torch.nn.Linear(widths.hidden * widths.layers, widths.fuse)

    def forward(self, x: Tensor) -> Tensor:
        outs = []
        for layer in self.layers:
            x = layer(x)
            outs.append(x)
        return self.lin(torch.cat(outs, dim=-1))


class SortedBoxMLP(torch.nn.Module):
    """The boxes of each frame sorted by class id, then by area (largest first),
    the first ``slots`` kept, each slot ``[box, one-hot class, present]``, flattened
    and mapped by an MLP to the graph width. Empty frames give zero rows."""

    def __init__(self, widths: Widths):
        super().__init__()
        self.slots = widths.slots
        self.slot_features = NODE_FEATURES + 1
        self.mlp = torch.nn.Sequential(
            LinearBlock(self.slots * self.slot_features, widths.fuse),
            LinearBlock(widths.fuse, widths.fuse), LinearBlock(widths.fuse, widths.graph))
        self.out_channels = widths.graph

    def sorted_slots(self, x: Tensor, batch: Tensor, num_graphs: int) -> Tensor:
        """``[B, slots * (5 + C)]``: each graph's sorted, padded boxes."""
        area = (x[:, 2] * x[:, 3]).clamp(0, 1)
        key = (batch.double() * (NUM_CLASSES + 1) + x[:, 4].double()) * 2 + (1 - area.double())
        order = torch.argsort(key, stable=True)
        x, b = x[order], batch[order]
        counts = torch.bincount(b, minlength=num_graphs)
        start = torch.cumsum(counts, 0) - counts
        rank = torch.arange(x.size(0), device=x.device) - start[b]
        keep = rank < self.slots
        feats = torch.cat([node_inputs(x), x.new_ones(x.size(0), 1)], dim=1)[keep]
        out = x.new_zeros(num_graphs, self.slots, self.slot_features)
        out[b[keep], rank[keep]] = feats
        return out.flatten(1)

    def forward(self, data) -> Tensor:
        num_graphs = data.num_graphs
        out = data.x.new_zeros(num_graphs, self.out_channels)
        if data.x.size(0) == 0:
            return out
        slots = self.sorted_slots(data.x, data.batch, num_graphs)
        nonempty = torch.bincount(data.batch, minlength=num_graphs) > 0
        out[nonempty] = self.mlp(slots[nonempty])
        return out


def _gnn(cls, widths: Widths, **kwargs) -> torch.nn.Module:
    return cls(NODE_FEATURES, widths.hidden, widths.layers, out_channels=widths.fuse,
               norm="batch_norm", jk="cat", **kwargs)


def model_factories(widths: Widths) -> Dict[str, Callable[[], torch.nn.Module]]:
    """Name → constructor of each compared model (all :class:`ORGOnly` with the same
    :class:`~org_pyg.pose.PoseHead`; only the graph branch differs)."""

    def org(**kwargs) -> torch.nn.Module:
        return ObjectRelationGraph(channels=widths.org, fuse_channels=widths.fuse,
                                   out_channels=widths.graph, k=widths.k, **kwargs)

    def with_head(branch: torch.nn.Module) -> torch.nn.Module:
        return ORGOnly(graph_branch=branch, hidden_channels=widths.head,
                       dropout=widths.dropout)

    def pooled(nodes: Callable[[], torch.nn.Module], uses_graph: bool):
        return lambda: with_head(PooledBranch(nodes(), uses_graph, widths))

    return {
        "ORGOnly": lambda: with_head(org()),
        "ORGOnly, one-hot class": lambda: with_head(org(class_encoding="onehot",
                                                        num_classes=NUM_CLASSES)),
        "EdgeCNN": pooled(lambda: _gnn(EdgeCNN, widths), True),
        "GIN": pooled(lambda: _gnn(GIN, widths), True),
        "GAT": pooled(lambda: _gnn(GAT, widths, heads=4), True),
        "DeepSets": pooled(lambda: DeepSetsNodes(widths), False),
        "sorted-box MLP": lambda: with_head(SortedBoxMLP(widths)),
    }


@dataclass
class Result:
    name: str
    params: int = 0
    seconds: List[float] = field(default_factory=list)
    t_err: List[float] = field(default_factory=list)  # test median per seed (m)
    r_err: List[float] = field(default_factory=list)  # test median per seed (deg)
    fit_t: List[float] = field(default_factory=list)  # train-split median per seed (m)
    changed: str = ""  # what a study row changes


def load_data(preset: str, scene_seed: int, root: Optional[str], graphs: Optional[str]):
    root = build_synthetic(preset, scene_seed, root=root)
    graphs = root.parent / f"{root.name}-graphs" if graphs is None else Path(graphs)
    drop = FilterClasses(drop=["person", "car"])
    data = {}
    for split in ("train", "test"):
        source = SyntheticScene(root, preset, scene_seed, split)
        data[split] = DetectionPoseDataset(graphs / split, source, transform=drop)
        # the same graphs with boxes in pixels of the detection image (clipped; the authors
        # feed [cy, cx, h, w] in pixels of a frame stretched to 341 px wide, unclipped)
        data[f"{split}-pixels"] = DetectionPoseDataset(
            graphs / split, source, transform=Compose([drop, PixelBoxes()]))
    # training graphs with a fifth of the detections dropped and the boxes jittered,
    # drawn anew each time a graph is read (the global torch RNG, seeded per run)
    data["train-augmented"] = DetectionPoseDataset(
        graphs / "train", SyntheticScene(root, preset, scene_seed, "train"),
        transform=Compose([drop, KeepRatio(0.8), BoxJitter(0.01)]))
    return data


@dataclass
class Variant:
    """One row of the ORGOnly study: the paper's ORGOnly with one thing changed."""

    name: str
    changed: str
    org: dict = field(default_factory=dict)  # ObjectRelationGraph arguments
    head_norm: Optional[str] = "batch_norm"  # norm of the pose head
    epochs_factor: int = 1
    schedule: bool = False  # lr / 10 at half of the epochs
    augmented: bool = False
    pixels: bool = False


def study_variants() -> List[Variant]:
    """The paper's ORGOnly and one change at a time: input encoding, normalisation,
    graph, augmentation, training length; and all helpful changes together."""
    onehot = {"class_encoding": "onehot", "num_classes": NUM_CLASSES}
    return [
        Variant("paper", "scalar class id, normalised boxes, BatchNorm, dynamic kNN"),
        Variant("one-hot class", "class as one-hot", org=onehot),
        Variant("class embedding", "class as a learned 64-d embedding",
                org={"class_encoding": "embedding", "num_classes": NUM_CLASSES}),
        Variant("pixel boxes", "boxes in detection-image pixels (near the authors' input)",
                pixels=True),
        Variant("no BatchNorm", "no norm in the relation layers, fuse and head",
                org={"norm": None}, head_norm=None),
        Variant("LayerNorm", "LayerNorm instead of BatchNorm everywhere",
                org={"norm": "layer_norm"}, head_norm="layer_norm"),
        Variant("static graph", "kNN graph of the inputs, kept for every layer",
                org={"dynamic": False}),
        Variant("augmented", "training boxes: KeepRatio(0.8) + BoxJitter(0.01)", augmented=True),
        Variant("4× epochs", "4× the epochs, lr / 10 at half", epochs_factor=4, schedule=True),
        Variant("one-hot + augmented + 4× epochs", "the three together", org=onehot,
                augmented=True, epochs_factor=4, schedule=True),
    ]


def study_model(variant: Variant, widths: Widths) -> torch.nn.Module:
    branch = ObjectRelationGraph(channels=widths.org, fuse_channels=widths.fuse,
                                 out_channels=widths.graph, k=widths.k, **variant.org)
    return ORGOnly(graph_branch=branch, hidden_channels=widths.head, dropout=widths.dropout,
                   norm=variant.head_norm)


def run_study(data, widths: Widths, epochs: int, seeds: List[int],
              variants: Optional[List[str]] = None, log=print) -> List["Result"]:
    """Trains every study variant for every seed (same loop, data and head as the
    leaderboard); test and training-split medians per seed."""
    results = []
    for v in study_variants():
        if variants and v.name not in variants:
            continue
        train_set = data["train-pixels" if v.pixels else
                         "train-augmented" if v.augmented else "train"]
        test_set = data["test-pixels" if v.pixels else "test"]
        n_epochs = epochs * v.epochs_factor
        res = Result(v.name, changed=v.changed)
        for seed in seeds:
            torch.manual_seed(seed)
            model = study_model(v, widths)
            res.params = sum(p.numel() for p in model.parameters())
            t0 = time.perf_counter()
            losses = train(model, train_set, n_epochs, seed=seed,
                           milestones=[n_epochs // 2] if v.schedule else ())
            res.seconds.append(time.perf_counter() - t0)
            _score(res, model, data["train-pixels" if v.pixels else "train"], test_set)
            log(f"study {v.name} seed {seed}: {res.seconds[-1]:.1f} s, final loss "
                f"{losses[-1]:.3f}, test median {res.t_err[-1]:.3f} m / {res.r_err[-1]:.2f} "
                f"deg, train median {res.fit_t[-1]:.3f} m")
        results.append(res)
    return results


def _score(res: "Result", model: torch.nn.Module, train_set, test_set) -> None:
    t, r = errors(test_set, *predict(model, test_set))
    res.t_err.append(t)
    res.r_err.append(r)
    res.fit_t.append(errors(train_set, *predict(model, train_set))[0])


def run(data, widths: Widths, epochs: int, seeds: List[int],
        models: Optional[List[str]] = None, log=print) -> List[Result]:
    train_set, test_set = data["train"], data["test"]
    mean = train_set.y.mean(0, keepdim=True)
    constant = Result("constant (train mean)")
    t, r = errors(test_set, mean.expand(len(test_set), 6), test_set.y)
    constant.t_err.append(t)
    constant.r_err.append(r)
    constant.fit_t.append(errors(train_set, mean.expand(len(train_set), 6), train_set.y)[0])
    nearest = Result("nearest set")
    t, r = errors(test_set, nearest_set(train_set, test_set), test_set.y)
    nearest.t_err.append(t)
    nearest.r_err.append(r)
    results = [constant, nearest]
    for name, factory in model_factories(widths).items():
        if models and name not in models:
            continue
        res = Result(name)
        for seed in seeds:
            torch.manual_seed(seed)
            model = factory()
            res.params = sum(p.numel() for p in model.parameters())
            t0 = time.perf_counter()
            losses = train(model, train_set, epochs, seed=seed)
            res.seconds.append(time.perf_counter() - t0)
            _score(res, model, train_set, test_set)
            log(f"{name} seed {seed}: {res.seconds[-1]:.1f} s, final loss {losses[-1]:.3f}, "
                f"test median {res.t_err[-1]:.3f} m / {res.r_err[-1]:.2f} deg, train median "
                f"{res.fit_t[-1]:.3f} m")
        results.append(res)
    return results


def format_table(results: List[Result]) -> str:
    lines = ["| model | params | train s / seed | test median t (m) | test median r (°) | "
             "train median t (m) |", "|---|---|---|---|---|---|"]
    for r in results:
        secs = f"{statistics.mean(r.seconds):.2f}" if r.seconds else "—"
        params = f"{r.params:,}" if r.params else "—"
        lines.append(f"| {r.name} | {params} | {secs} | {mean_std(r.t_err, 3)} | "
                     f"{mean_std(r.r_err, 2)} | {mean_std(r.fit_t, 3) if r.fit_t else '—'} |")
    return "\n".join(lines)


def format_study(results: List[Result]) -> str:
    lines = ["| ORGOnly variant | changed from the paper's | train s / seed | test median t (m) "
             "| test median r (°) | train median t (m) |", "|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.name} | {r.changed} | {statistics.mean(r.seconds):.2f} | "
                     f"{mean_std(r.t_err, 3)} | {mean_std(r.r_err, 2)} | {mean_std(r.fit_t, 3)} |")
    return "\n".join(lines)


def describe(data, widths: Widths, epochs: int, seeds: List[int], preset: str) -> str:
    nodes = [g.num_nodes for g in data["train"]]
    return (f"Synthetic `{preset}` scene, person / car detections dropped: "
            f"{len(data['train'])} training / {len(data['test'])} test graphs "
            f"(appearance-shifted split), {statistics.mean(nodes):.1f} detections per "
            f"training frame. Every model: the ORGOnly pose head "
            f"(`PoseHead({widths.graph}, {widths.head})`, dropout {widths.dropout}) on a "
            f"{widths.graph}-wide graph feature; Adam lr 1e-3, weight decay 5e-4, batch 32, "
            f"{epochs} epoch{'s' if epochs != 1 else ''}, PoseNet loss with learned weighting; seeds {seeds}. "
            f"ORGOnly: relation layers {widths.org}, fuse {widths.fuse}, k = {widths.k}, "
            f"dynamic graphs, scalar class id (or one-hot). EdgeCNN / GIN / GAT (4 heads): "
            f"{widths.layers} layers of {widths.hidden}, batch norm, `jk=\"cat\"` → "
            f"{widths.fuse}, on the static kNN graph (k = {widths.k}, no self loops) of "
            f"box ‖ one-hot class; DeepSets: the same per-node stack without edges; "
            f"sorted-box MLP: {widths.slots} slots of box ‖ one-hot class ‖ present, sorted "
            f"by class then area, MLP {widths.fuse}-{widths.fuse}-{widths.graph}. Errors are "
            f"per-seed test-split medians, mean ± std over seeds; train s is one seed's "
            f"training time (1 torch thread).")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small", choices=("tiny", "small", "full"))
    parser.add_argument("--scene-seed", type=int, default=0, help="seed of the synthetic scene")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="training seeds (initialisation, shuffling, dropout)")
    parser.add_argument("--epochs", type=int, default=80)
    parser.add_argument("--models", nargs="+", default=None,
                        help="run only these models (default: all)")
    parser.add_argument("--study", nargs="*", default=None, metavar="VARIANT",
                        help="run only these ORGOnly study variants (no names: none)")
    parser.add_argument("--root", default=None, help="synthetic build folder (default: the cache)")
    parser.add_argument("--graphs", default=None,
                        help="folder of the DetectionPoseDatasets (default: <build>-graphs)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (small graphs train fastest on one)")
    parser.add_argument("--quick", action="store_true",
                        help="smoke run: tiny preset, 1 epoch, 1 seed")
    parser.add_argument("--write", type=Path, help="Markdown file to update")
    args = parser.parse_args(argv)
    if args.quick:
        args.preset, args.epochs, args.seeds = "tiny", 1, args.seeds[:1]
    torch.set_num_threads(args.threads)

    widths = Widths()
    data = load_data(args.preset, args.scene_seed, args.root, args.graphs)
    setup = describe(data, widths, args.epochs, args.seeds, args.preset)
    print(setup, flush=True)
    t0 = time.perf_counter()
    log = lambda line: print(line, flush=True)  # noqa: E731
    results = run(data, widths, args.epochs, args.seeds, args.models, log=log)
    table = format_table(results)
    study = ""
    if args.study is None or args.study:
        study = format_study(run_study(data, widths, args.epochs, args.seeds,
                                       args.study or None, log=log))
    total = time.perf_counter() - t0
    print(f"\n{table}\n\n{study}\n\ntotal {total:.0f} s")
    if args.write:
        argv_text = " ".join(sys.argv[1:] if argv is None else argv)
        body = (f"{header('Graph models on detection sets', 'graph_leaderboard.py', argv_text)}"
                f"  \nTotal time: {total:.0f} s\n\n{setup}\n\n{table}")
        if study:
            body += (f"\n\n### What matters for ORGOnly\n\nThe paper's ORGOnly (the first "
                     f"row's model) with one change at a time, same data, loop, head and "
                     f"seeds; `augmented` and the last row apply `KeepRatio` / `BoxJitter` "
                     f"to the training graphs only.\n\n{study}")
        write_section(args.write, body, SECTION)
    return 0


if __name__ == "__main__":
    sys.exit(main())
