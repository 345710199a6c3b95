import numpy as np
import pytest

matplotlib = pytest.importorskip("matplotlib")
from matplotlib.figure import Figure  # noqa: E402

from org_pyg.eval import plots  # noqa: E402


def _check_png(path, min_side=100, max_side=4000):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    h, w = img.shape[:2]
    assert min_side <= h <= max_side and min_side <= w <= max_side
    assert img[..., :3].std() > 0  # something was drawn
    return img


def _trajectory(n=50):
    s = np.linspace(0, 2 * np.pi, n)
    gt = np.stack([np.cos(s) * 10, np.sin(s) * 5, 0.1 * s], axis=1)
    rng = np.random.default_rng(0)
    pred = gt + rng.normal(scale=0.5, size=gt.shape)
    return gt, pred


@pytest.mark.parametrize("three_d", [False, True])
@pytest.mark.parametrize("with_errors", [False, True])
def test_plot_trajectory_writes_png(tmp_path, three_d, with_errors):
    gt, pred = _trajectory()
    err = np.linalg.norm(pred - gt, axis=1) if with_errors else None
    pred[3] = np.nan  # a missing frame is skipped
    path = tmp_path / "traj.png"
    fig = plots.plot_trajectory(gt, pred, errors=err, path=path, title="t", three_d=three_d)
    assert isinstance(fig, Figure)
    _check_png(path)


def test_plot_trajectory_top_view_axes():
    gt, pred = _trajectory()
    gt = gt[:, [2, 0, 1]]  # spread now along axes 1 and 2
    fig = plots.plot_trajectory(gt, gt)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "y (m)" and ax.get_ylabel() == "z (m)"
    fig = plots.plot_trajectory(gt, gt, axes=(0, 2))
    assert fig.axes[0].get_xlabel() == "x (m)"


def _segments(fig):
    from matplotlib.collections import LineCollection

    (col,) = [c for c in fig.axes[0].collections if isinstance(c, LineCollection)]
    return col


def test_plot_trajectory_draws_an_error_segment_per_frame():
    gt, pred = _trajectory(20)
    pred[3] = np.nan  # missing: no segment
    err = np.linalg.norm(pred - gt, axis=1)
    fig = plots.plot_trajectory(gt, pred, errors=err, axes=(0, 1))
    col = _segments(fig)
    segs = col.get_segments()
    assert len(segs) == 19
    ok = np.arange(20) != 3
    np.testing.assert_allclose([s_[0] for s_ in segs], pred[ok][:, :2])  # from the prediction
    np.testing.assert_allclose([s_[1] for s_ in segs], gt[ok][:, :2])  # to its ground truth
    np.testing.assert_allclose(col.get_array(), err[ok])  # coloured by the error
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert "error (to ground truth)" in labels
    # without errors the segments are drawn too, in one colour
    assert len(_segments(plots.plot_trajectory(gt, pred)).get_segments()) == 19


def test_plot_trajectory_shared_colour_scale():
    gt, pred = _trajectory(30)
    small = np.linspace(0.0, 0.5, 30)
    large = np.linspace(0.0, 2.0, 30)
    rng = plots.shared_error_range([small, {"translation": large}], quantile=1.0)
    assert rng == (0.0, 2.0)
    figs = [plots.plot_trajectory(gt, pred, errors=e, error_range=rng) for e in (small, large)]
    # the same error has the same colour in both plots
    for fig in figs:
        scatter = [c for c in fig.axes[0].collections if c not in (_segments(fig),)][0]
        assert scatter.norm.vmin == 0.0 and scatter.norm.vmax == 2.0
        assert _segments(fig).norm.vmax == 2.0
        colourbar = fig.axes[1]
        assert colourbar.get_ylim() == (0.0, 2.0)
    a = figs[0].axes[0].collections[-1].to_rgba(np.array([0.5]))
    b = figs[1].axes[0].collections[-1].to_rgba(np.array([0.5]))
    np.testing.assert_array_equal(a, b)
    # each with its own scale (the default), 0.5 m differs
    own = [plots.plot_trajectory(gt, pred, errors=e) for e in (small, large)]
    assert own[0].axes[0].collections[-1].norm.vmax == pytest.approx(0.5)
    # the default quantile keeps a far-off frame from washing out the rest
    outlier = np.concatenate([small, [100.0]])
    assert plots.shared_error_range([outlier])[1] < 1.0
    with pytest.raises(ValueError, match="error_range"):
        plots.plot_trajectory(gt, pred, errors=small, error_range=(1.0, 1.0))


def test_plot_trajectory_errors():
    gt, pred = _trajectory()
    with pytest.raises(ValueError, match="pred_t"):
        plots.plot_trajectory(gt, pred[:10])
    with pytest.raises(ValueError, match="errors"):
        plots.plot_trajectory(gt, pred, errors=np.zeros(3))


def _scene():
    rng = np.random.default_rng(1)
    img = (rng.random((120, 160, 3)) * 255).astype(np.uint8)
    # normalised cx, cy, w, h (the library's Detections.boxes)
    boxes = np.array([[0.5, 0.5, 0.3, 0.3], [0.2, 0.2, 0.1, 0.1], [0.8, 0.3, 0.1, 0.2],
                      [0.3, 0.8, 0.2, 0.1], [0.9, 0.9, 0.05, 0.05]])
    return img, boxes


def test_plot_object_graph_edge_index(tmp_path):
    import torch

    from org_pyg.nn import knn_graph

    img, boxes = _scene()
    edge_index = knn_graph(torch.tensor(boxes[:, :2], dtype=torch.float32), k=3, loop=True)
    path = tmp_path / "graph.png"
    fig = plots.plot_object_graph(img, boxes, edge_index, node=0, path=path,
                                  labels=["chair", "lamp", "tv", "desk", "cup"])
    assert isinstance(fig, Figure)
    out = _check_png(path, min_side=100, max_side=400)
    # the image keeps its pixel size; the legend adds a band below it
    ax = fig.axes[0]
    renderer = fig.canvas.get_renderer()
    image_box = ax.get_window_extent(renderer)
    assert (round(image_box.width), round(image_box.height)) == (160, 120)
    assert out.shape[0] > 120 and out.shape[1] >= 160
    # k = 3 counting the node itself: two edges drawn (boxes 2 and 3), the nearer
    # one in pixels (box 3, 48 px away against 54 px) thicker and darker
    lines = fig.axes[0].get_lines()
    assert len(lines) == 2
    by_end = {(round(ln.get_xdata()[1]), round(ln.get_ydata()[1])): ln for ln in lines}
    near, far = by_end[(48, 96)], by_end[(128, 36)]
    assert near.get_linewidth() > far.get_linewidth()
    assert sum(near.get_color()[:3]) < sum(far.get_color()[:3])


def _inside(inner, outer, tol=0.5):
    return (inner.x0 >= outer.x0 - tol and inner.y0 >= outer.y0 - tol
            and inner.x1 <= outer.x1 + tol and inner.y1 <= outer.y1 + tol)


def test_plot_object_graph_title_legend_and_caption_fit(tmp_path):
    img, boxes = _scene()
    table = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 4], [0, 1, 2], [2, 3, 0]])
    title = "walk_0 frame 7: the kNN edges of the largest box, drawn over the frame"
    caption = ("Neighbours are chosen in feature space (box and class), not in the "
               "image: a neighbour may lie across the frame.")
    fig = plots.plot_object_graph(img, boxes, table, node=0, title=title, caption=caption,
                                  labels=["chair", "lamp", "tv", "desk", "cup"],
                                  distances=np.array([[0.1, 0.5, 0.3]] * 5),
                                  path=tmp_path / "g.png")
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    figure, image = fig.bbox, ax.get_window_extent(renderer)
    # the title is whole, inside the figure and above the image (the long one wrapped)
    assert ax.title.get_text().replace("\n", " ") == title
    title_box = ax.title.get_window_extent(renderer)
    assert _inside(title_box, figure) and title_box.y0 >= image.y1 - 0.5
    # the legend names the highlighted node and the edge shading, below the image
    (legend,) = fig.legends
    texts = [t.get_text() for t in legend.get_texts()]
    assert texts[0].startswith("chair (box 0): the node whose edges are drawn")
    assert any("nearest neighbour" in t and "dark, thick" in t for t in texts)
    assert any("farthest neighbour" in t and "light, thin" in t for t in texts)
    # distances were given, so the legend does not claim pixels
    assert not any("pixels" in t for t in texts)
    legend_box = legend.get_window_extent(renderer)
    assert _inside(legend_box, figure) and legend_box.y1 <= image.y0 + 0.5
    # the legend's edge samples are the colours of the nearest and farthest edges drawn
    by_end = {(round(ln.get_xdata()[1]), round(ln.get_ydata()[1])): ln for ln in ax.get_lines()}
    nearest, farthest = by_end[(32, 24)], by_end[(128, 36)]  # box 1 (0.1), box 2 (0.5)
    handles = legend.legend_handles
    assert handles[2].get_color() == nearest.get_color()
    assert handles[3].get_color() == farthest.get_color()
    (cap,) = fig.texts
    assert "feature space (box and class), not in the" in cap.get_text().replace("\n", " ")
    cap_box = cap.get_window_extent(renderer)
    assert _inside(cap_box, figure) and cap_box.y1 <= legend_box.y0 + 0.5
    _check_png(tmp_path / "g.png")
    # without distances the shading is by pixel distance, and the legend says so
    fig = plots.plot_object_graph(img, boxes, table, node=0)
    assert "pixels" in " ".join(t.get_text() for t in fig.legends[0].get_texts())
    assert not plots.plot_object_graph(img, boxes, table, legend=False).legends


def test_plot_object_graph_table_and_torch_image(tmp_path):
    import torch

    img, boxes = _scene()
    table = np.array([[1, 2, -1], [0, 2, 3], [0, 1, 4], [0, 1, 2], [2, 3, 0]])
    timg = torch.from_numpy(img).permute(2, 0, 1).float() / 255.0
    path = tmp_path / "graph_table"  # no extension: PNG
    fig = plots.plot_object_graph(timg, boxes, table, path=path)
    assert len(fig.axes[0].get_lines()) == 2  # node 0 (largest box): 1 and 2, padding dropped
    _check_png(path.with_suffix(".png"))
    # NeighborTable
    from org_pyg.nn import knn_table

    nt = knn_table(torch.tensor(boxes[:, :2], dtype=torch.float32), None, k=2)
    plots.plot_object_graph(None, boxes, nt, node=4, image_size=(160, 120),
                            path=tmp_path / "nt.png")
    _check_png(tmp_path / "nt.png")
    with pytest.raises(ValueError, match="node"):
        plots.plot_object_graph(img, boxes, table, node=7)
    with pytest.raises(ValueError, match="boxes"):
        plots.plot_object_graph(img, boxes[:, :3], table)


def test_plot_object_graph_detections_record(tmp_path):
    from org_pyg.data.detections import Detections

    img, boxes = _scene()
    det = Detections(boxes=boxes, class_ids=np.arange(5), scores=np.ones(5),
                     class_names=["a", "b", "c", "d", "e"], image_size=(160, 120))
    table = np.array([[1, 2], [0, 2], [0, 1], [0, 1], [2, 3]])
    plots.plot_object_graph(img, det, table, path=tmp_path / "det.png")
    _check_png(tmp_path / "det.png")


def test_plot_error_cdf(tmp_path):
    rng = np.random.default_rng(2)
    a = {"translation": rng.random(50), "rotation": rng.random(50) * 10}
    b = {"translation": np.concatenate([rng.random(45) * 2, [np.nan] * 5]),
         "rotation": rng.random(50) * 20}
    for kind in ("translation", "rotation"):
        path = tmp_path / f"cdf_{kind}.png"
        fig = plots.plot_error_cdf({"PoseNet": a, "ORGPoseNet": b}, kind=kind, path=path)
        assert isinstance(fig, Figure)
        assert len(fig.axes[0].get_lines()) == 2
        _check_png(path)
    # plain arrays (e.g. DCRE), a missing frame keeps the curve below 1
    fig = plots.plot_error_cdf({"m": np.array([0.01, 0.2, np.nan, 0.6])}, kind="dcre",
                               thresholds=(0.05, 0.15), log_x=True, path=tmp_path / "d.png")
    ys = fig.axes[0].get_lines()[0].get_ydata()
    assert ys.max() == pytest.approx(0.75)
    _check_png(tmp_path / "d.png")
    with pytest.raises(KeyError, match="rotation"):
        plots.plot_error_cdf({"m": {"translation": np.zeros(3)}}, kind="rotation")


def _records():
    recs = [{"event": "start", "step": 0, "epoch": 0}]
    step = 0
    for epoch in range(1, 5):
        for _ in range(3):
            step += 1
            recs.append({"event": "step", "step": step, "epoch": epoch, "loss": 2.0 - 0.1 * step})
        recs.append({"event": "epoch", "step": step, "epoch": epoch, "loss": 2.0 - 0.1 * step,
                     "lr_head": 1e-3})
        if epoch % 2 == 0:
            recs.append({"event": "val", "step": step, "epoch": epoch,
                         "median_translation": 1.0 / epoch, "median_rotation": 10.0 / epoch})
        recs.append({"event": "checkpoint", "step": step, "epoch": epoch, "path": "x"})
    return recs


def test_plot_training_curves(tmp_path):
    import json

    fig = plots.plot_training_curves(_records(), path=tmp_path / "curves.png", title="run a")
    loss_ax, val_ax, rot_ax = fig.axes
    by_label = {ln.get_label(): ln for ln in loss_ax.get_lines()}
    np.testing.assert_array_equal(by_label["logged steps"].get_xdata(), np.arange(1, 13))
    np.testing.assert_array_equal(by_label["epoch mean"].get_xdata(), [3, 6, 9, 12])
    (t_line,) = val_ax.get_lines()
    (r_line,) = rot_ax.get_lines()
    np.testing.assert_array_equal(t_line.get_xdata(), [6, 12])
    np.testing.assert_allclose(t_line.get_ydata(), [0.5, 0.25])
    np.testing.assert_allclose(r_line.get_ydata(), [5.0, 2.5])
    assert [t.get_text() for t in val_ax.get_legend().get_texts()] == [
        "translation (m)", "rotation (°)"]
    assert val_ax.get_ylabel() == "translation (m)" and rot_ax.get_ylabel() == "rotation (°)"
    assert loss_ax.get_title() == "training loss" and fig._suptitle.get_text() == "run a"
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        assert fig.bbox.contains(*ax.get_tightbbox(renderer).min)
        assert fig.bbox.contains(*ax.get_tightbbox(renderer).max)
    _check_png(tmp_path / "curves.png")

    # from a file: a resume at step 6 drops the steps 7..9 logged before it, and a
    # line cut short at the end is left out
    recs = _records()
    head = [r for r in recs if r["step"] <= 9]
    resumed = [{"event": "resume", "step": 6, "epoch": 2}] + [r for r in recs if r["step"] > 6]
    log = tmp_path / "metrics.jsonl"
    log.write_text("".join(json.dumps(r) + "\n" for r in head + resumed) + '{"event": "st')
    read = plots.read_metrics_log(tmp_path)
    steps = [r["step"] for r in read if r["event"] == "step"]
    assert steps == list(range(1, 13))
    fig = plots.plot_training_curves(log)
    assert len(fig.axes[0].get_lines()[0].get_xdata()) == 12

    # without validation the right panel says so
    fig = plots.plot_training_curves([r for r in recs if r["event"] != "val"])
    assert "no validation records" in fig.axes[1].texts[0].get_text()
    with pytest.raises(ValueError, match="no step, epoch or val records"):
        plots.plot_training_curves([{"event": "start", "step": 0}])
    log.write_text('{"event": "step", "step": 1, "loss": 1}\nnot json\n{"event": "end"}\n')
    with pytest.raises(ValueError, match="line 2"):
        plots.read_metrics_log(log)


def test_lazy_plot_names():
    import org_pyg.eval as ev

    assert ev.plot_error_cdf is plots.plot_error_cdf
    assert ev.plot_object_graph is plots.plot_object_graph
    assert ev.plot_training_curves is plots.plot_training_curves
