"""Pose from detection sets alone: ORGOnly beside a stock PyG EdgeCNN.

Both models see only the detected boxes of each frame (no image), as a
``DetectionPoseDataset`` of the synthetic scene: ORGOnly (the ORG network with
dynamic kNN graphs and the ORGPoseNet head) and PyG's ``EdgeCNN`` on the static
kNN graph of the boxes, mean ‖ max pooled, with a linear head. They train with
the PoseNet loss on the training split and are evaluated on the
appearance-shifted test split (boxes do not change with lighting or fog, but the
test split has other walks and more people and cars). Two reference rows: "mean
pose" always predicts the training mean; "nearest set" takes the pose of the
training frame whose detections (per static class: count, mean box centre and
width) are nearest, a model-free measure of how much pose the boxes carry.

On this scene the nearest set beats both learned models (see the benchmark table
"Graph models on detection sets" in docs/benchmarks.md, where it beats every graph
model tried), and the example prints why after its table:

* the test walks follow the same three routes as the training walks, so nearly
  every test view has a training frame close to it; the lookup returns that
  frame's pose, and its error cannot be lower than the distance from the test pose
  to the nearest training pose (printed as the lookup's floor);
* the lookup describes the static classes only, so the extra people and cars of
  the test split do not reach it, while the models see every detection unless
  ``--drop-dynamic`` removes them;
* trained long enough, the models fit the training split much better than the
  test split (both medians are printed): they overfit the training walks.

A lookup can only answer poses it has stored; a regressor can answer poses between
them, which is where learning is needed (test views away from the training routes,
and a map too large to store every view). This scene does not test that.

    python examples/detection_graphs.py                 # small scene, under a minute
    python examples/detection_graphs.py --preset tiny --epochs 2   # smoke run
"""
import argparse
import textwrap
import time

import numpy as np
import torch
from torch_geometric.loader import DataLoader
from torch_geometric.nn import global_max_pool, global_mean_pool
from torch_geometric.nn.models import EdgeCNN

from org_pyg.data import FilterClasses
from org_pyg.data.datasets.synthetic import CLASS_NAMES, SyntheticScene, build_synthetic
from org_pyg.data.graph_dataset import DetectionPoseDataset
from org_pyg.nn import knn_graph
from org_pyg.pose import ORGOnly, PoseNetCriterion
from org_pyg.geometry import quaternion_angular_error, translation_error


class KNNEdgeCNN(torch.nn.Module):
    """A stock PyG EdgeCNN on the kNN graph of the boxes (centre, size and a
    one-hot class), mean ‖ max pooled per graph, then a linear pose head."""

    def __init__(self, num_classes: int, hidden: int = 64, layers: int = 3, k: int = 5):
        super().__init__()
        self.num_classes, self.k = num_classes, k
        self.gnn = EdgeCNN(4 + num_classes, hidden, layers, hidden)
        self.head = torch.nn.Sequential(torch.nn.Linear(2 * hidden, 256), torch.nn.ReLU(),
                                        torch.nn.Linear(256, 6))

    def forward(self, batch):
        cls = torch.nn.functional.one_hot(batch.x[:, 4].long(), self.num_classes).float()
        x = torch.cat([batch.x[:, :4], cls], dim=1)
        edge_index = knn_graph(x, self.k, batch.batch, loop=False)
        h = self.gnn(x, edge_index)
        n = batch.num_graphs
        g = torch.cat([global_mean_pool(h, batch.batch, n), global_max_pool(h, batch.batch, n)],
                      dim=1)
        return self.head(g)


def errors(dataset, pred, target):
    """Median translation (m) and rotation (deg) errors of normalised poses."""
    t_hat, q_hat = dataset.to_poses(pred)
    t, q = dataset.to_poses(target)
    return (float(translation_error(t_hat, t).median()),
            float(quaternion_angular_error(q_hat, q).median()))


def set_descriptor(dataset, num_static: int = 10):
    """Per frame: for each static class its clipped count, mean box centre and
    width, ``[N, 4 * num_static]``."""
    out = []
    for g in dataset:
        v = torch.zeros(num_static, 4)
        cls = g.x[:, 4].long()
        keep = cls < num_static
        for c, box in zip(cls[keep].tolist(), g.x[keep, :3]):
            v[c] += torch.cat([torch.ones(1), box])
        n = v[:, :1].clamp_min(1)
        v[:, 1:] /= n
        v[:, 0] = v[:, 0].clamp(max=3) / 3
        out.append(v.flatten())
    return torch.stack(out)


def nearest_set(train, test):
    """Training targets of the nearest detection sets of the test frames."""
    j = torch.cdist(set_descriptor(test), set_descriptor(train)).argmin(1)
    return train.y[j]


def lookup_floor(train, test):
    """Median distance (m) and angle (deg) from each test pose to the nearest
    training pose (each found separately): no lookup of training poses can do
    better."""
    t_train, q_train = train.to_poses(train.y)
    t_test, q_test = test.to_poses(test.y)
    t = torch.cdist(t_test.double(), t_train.double()).min(1).values
    dots = (q_test.double() @ q_train.double().T).abs().clamp(max=1.0)
    r = torch.rad2deg(2 * torch.acos(dots.max(1).values))
    return float(t.median()), float(r.median())


def explain(rows, fits, floor, drop_dynamic):
    """Lines that say why the nearest set beats the learned models (or that it
    does not), from the numbers of this run."""
    nearest = rows[1]
    learned = rows[2:]
    best = min(learned, key=lambda r: r[3])
    if best[3] < nearest[3]:
        return [f"{best[0]} beats the nearest-set lookup on translation "
                f"({best[3]:.3f} m against {nearest[3]:.3f} m)."]
    lines = [f"The nearest-set lookup beats the learned models ({nearest[3]:.3f} m against "
             f"{best[3]:.3f} m for {best[0]}, the best of them). Why, on this scene:",
             f"- the test walks follow the training routes, so the lookup mostly finds a "
             f"training frame near the test view; its floor (each test pose to the nearest "
             f"training pose) is {floor[0]:.3f} m, {floor[1]:.2f} deg",
             "- the lookup describes the static classes only; the models see every "
             + ("detection too, as --drop-dynamic removed the people and cars"
                if drop_dynamic else
                "detection, and the test split has more people and cars "
                "(--drop-dynamic removes them)")]
    test = {r[0]: r[3] for r in learned}
    gaps = ", ".join(f"{name} {fits[name]:.3f} m train / {test[name]:.3f} m test"
                     for name in fits)
    if all(fits[name] < test[name] for name in fits):
        lines.append(f"- the models fit their training frames better than the test frames "
                     f"({gaps}): they overfit the training walks")
    else:
        lines.append(f"- the models do not fit their training frames yet either ({gaps}): "
                     f"they need more epochs (--epochs)")
    lines.append("A lookup can only answer poses it has stored; learning is needed for views "
                 "between them, which this scene's test split does not ask for.")
    return lines


def predict(model, dataset):
    model.eval()
    preds, targets = [], []
    with torch.no_grad():
        for batch in DataLoader(dataset, batch_size=256):
            preds.append(model(batch))
            targets.append(batch.y)
    return torch.cat(preds), torch.cat(targets)


def train(model, dataset, epochs, lr=1e-3, batch_size=32, seed=0, milestones=()):
    """PoseNet loss with learned weighting and Adam (weight decay 5e-4 on the model);
    the lr is divided by 10 at each epoch of ``milestones``. Returns the mean loss of
    each epoch."""
    torch.manual_seed(seed)
    criterion = PoseNetCriterion()
    opt = torch.optim.Adam([{"params": model.parameters(), "weight_decay": 5e-4},
                            {"params": criterion.parameters(), "weight_decay": 0.0}], lr=lr)
    schedule = torch.optim.lr_scheduler.MultiStepLR(opt, list(milestones), 0.1)
    batch_size = min(batch_size, len(dataset))
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=True, drop_last=True,
                        generator=torch.Generator().manual_seed(seed))
    losses = []
    for _ in range(epochs):
        model.train()
        total = 0.0
        for batch in loader:
            loss, _ = criterion(model(batch), batch.y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item()
        schedule.step()
        losses.append(total / max(1, len(loader)))
    return losses


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="small", choices=("tiny", "small", "full"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--root", default=None, help="synthetic build folder (default: the cache)")
    p.add_argument("--graphs", default=None,
                   help="folder of the DetectionPoseDatasets (default: <build>-graphs beside "
                        "the build, so a rebuilt scene never finds foreign files inside)")
    p.add_argument("--drop-dynamic", action="store_true",
                   help="remove person / car detections (FilterClasses) from both splits")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (small graphs train fastest on one; more threads "
                        "on a busy machine can be many times slower)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)

    root = build_synthetic(args.preset, args.seed, root=args.root)
    graphs = root.parent / f"{root.name}-graphs" if args.graphs is None else args.graphs
    transform = FilterClasses(drop=["person", "car"]) if args.drop_dynamic else None
    data = {split: DetectionPoseDataset(
        f"{graphs}/{split}", SyntheticScene(root, args.preset, args.seed, split),
        transform=transform) for split in ("train", "test")}
    nodes = [g.num_nodes for g in data["train"]]
    print(f"synthetic {args.preset} (seed {args.seed}): {len(data['train'])} train / "
          f"{len(data['test'])} test graphs, {np.mean(nodes):.1f} detections per frame")

    torch.manual_seed(args.seed)
    # ORG at half the paper's ORG widths (fuse / graph / head 256) to train in seconds on CPU
    models = {"ORGOnly": ORGOnly(org={"channels": [32, 32, 64, 128], "fuse_channels": 256,
                                      "out_channels": 256}, hidden_channels=256, dropout=0.1),
              "EdgeCNN (kNN)": KNNEdgeCNN(len(CLASS_NAMES))}
    rows = []
    train_y = data["train"].y
    mean = train_y.mean(0, keepdim=True).expand(len(data["test"]), 6)
    rows.append(("mean pose", 0, 0.0, *errors(data["test"], mean, data["test"].y)))
    rows.append(("nearest set", 0, 0.0, *errors(data["test"], nearest_set(data["train"],
                                                                          data["test"]),
                                                 data["test"].y)))
    fits = {}
    for name, model in models.items():
        t0 = time.perf_counter()
        losses = train(model, data["train"], args.epochs, seed=args.seed)
        seconds = time.perf_counter() - t0
        fit = errors(data["train"], *predict(model, data["train"]))
        pred, target = predict(model, data["test"])
        params = sum(p.numel() for p in model.parameters())
        rows.append((name, params, seconds, *errors(data["test"], pred, target)))
        fits[name] = fit[0]
        print(f"{name}: loss {losses[0]:.3f} -> {losses[-1]:.3f} in {args.epochs} epochs; "
              f"train split median {fit[0]:.3f} m, {fit[1]:.2f} deg")
    print(f"\n{'model':<15} {'params':>9} {'train s':>8} {'median t (m)':>13} "
          f"{'median r (deg)':>15}   (test split)")
    for name, params, seconds, t_err, r_err in rows:
        print(f"{name:<15} {params:>9} {seconds:>8.1f} {t_err:>13.3f} {r_err:>15.2f}")
    print()
    for line in explain(rows, fits, lookup_floor(data["train"], data["test"]),
                        args.drop_dynamic):
        print(textwrap.fill(line, 88, subsequent_indent="  " if line.startswith("-") else ""))
    return rows


if __name__ == "__main__":
    main()
