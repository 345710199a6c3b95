r"""Figures for relocalization results: trajectories (the paper's Fig. 4), object
graphs (Fig. 5) and error CDFs.

Every function builds a :class:`matplotlib.figure.Figure` directly (no ``pyplot``
state, no display needed, works on headless machines), returns it so notebooks
show it, and writes it to ``path`` when one is given. The file format follows the
extension of ``path`` (``.png``, ``.pdf``, ``.svg``, ...); a path without an
extension gets ``.png``.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["plot_trajectory", "shared_error_range", "plot_object_graph", "plot_error_cdf",
           "plot_training_curves", "read_metrics_log", "save_figure"]

PathLike = Union[str, os.PathLike]
_AXIS_NAMES = ("x", "y", "z")


def _numpy(x, name: str, dtype=np.float64) -> np.ndarray:
    if hasattr(x, "detach"):  # torch tensor
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x, dtype=dtype)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name}: expected a numeric array, got {type(x).__name__}") from e


def _new_figure(figsize: Tuple[float, float], dpi: int) -> Figure:
    fig = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: PathLike, dpi: Optional[int] = None) -> Path:
    """Writes ``fig`` to ``path`` (parent folders created; ``.png`` appended when the
    path has no extension) and returns the path written."""
    path = Path(path)
    if not path.suffix:
        path = path.with_suffix(".png")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi if dpi is not None else fig.dpi, bbox_inches="tight")
    return path


def _error_values(errors, n: int) -> Optional[np.ndarray]:
    if errors is None:
        return None
    if isinstance(errors, Mapping):
        if "translation" not in errors:
            raise KeyError("errors: a dict must hold 'translation' (as from pose_errors)")
        errors = errors["translation"]
    e = _numpy(errors, "errors").reshape(-1)
    if e.size != n:
        raise ValueError(f"errors: expected {n} values (one per frame), got {e.size}")
    return e


def _colour_range(err: np.ndarray, error_range) -> Tuple[float, float]:
    if error_range is not None:
        lo, hi = (float(v) for v in error_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"error_range must be (low, high) with low < high, got "
                             f"{tuple(error_range)}")
        return lo, hi
    e = err[np.isfinite(err)]
    if not e.size:
        return 0.0, 1.0
    lo, hi = float(e.min()), float(e.max())
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def shared_error_range(errors: Sequence, quantile: float = 0.95) -> Tuple[float, float]:
    r"""One colour scale for the trajectory plots of several models (pass it to each
    :func:`plot_trajectory` as ``error_range``): from 0 to the ``quantile`` of all
    their finite errors together, so that a few far-off frames do not wash out the
    rest (larger errors take the top colour).

    Args:
        errors: one per model, each ``[N_m]`` errors or a
            :func:`~org_pyg.eval.metrics.pose_errors` dict.
        quantile: where the top of the scale lies, in ``(0, 1]``.

    Returns:
        ``(0.0, high)``.
    """
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0, 1], got {quantile}")
    values = [_numpy(e["translation"] if isinstance(e, Mapping) else e, "errors").reshape(-1)
              for e in errors]
    e = np.concatenate(values) if values else np.zeros(0)
    e = e[np.isfinite(e)]
    high = float(np.quantile(e, quantile)) if e.size else 0.0
    return 0.0, high if high > 0.0 else 1.0


def _top_view_axes(gt_t: np.ndarray) -> Tuple[int, int]:
    finite = gt_t[np.all(np.isfinite(gt_t), axis=1)]
    spread = finite.std(axis=0) if len(finite) else np.zeros(3)
    a, b = sorted(np.argsort(-spread, kind="stable")[:2].tolist())
    return a, b


def plot_trajectory(gt_t, pred_t, errors=None, path: Optional[PathLike] = None,
                    title: Optional[str] = None, three_d: bool = False,
                    axes: Optional[Tuple[int, int]] = None, error_label: str = "error (m)",
                    error_range: Optional[Tuple[float, float]] = None,
                    figsize: Tuple[float, float] = (6.0, 5.0), dpi: int = 100) -> Figure:
    r"""Predicted against ground-truth camera positions, as in the paper's Fig. 4.

    The ground truth is drawn as a black line, and a thin segment joins each
    prediction to its ground-truth position (the error itself). Without ``errors``
    the prediction is a red line; with ``errors`` each predicted position is a dot,
    it and its segment coloured by its error (``viridis``, colour bar on the side).
    Frames whose prediction is not finite (missing) are left out.

    **Comparing models.** By default the colour scale spans this plot's errors, so
    the same colour means different errors in two plots. Give several plots the
    same ``error_range`` to compare them side by side: then one error has one colour
    in all of them (errors outside the range take the end colours; the colour bar's
    arrows say so).

    **Top view** (default): the two world axes along which the ground truth spreads
    most (largest standard deviation), in increasing axis order, unless ``axes``
    names them. For RobotCar (northing, easting, altitude) that is x–y; for indoor
    scenes whose vertical axis is y or z it is the floor plane. Both axes use the
    same scale. ``three_d=True`` draws all three axes instead (for indoor scenes).

    Args:
        gt_t: ground-truth camera centres ``[N, 3]`` (metres, world frame).
        pred_t: predicted camera centres ``[N, 3]``.
        errors: optional per-frame errors ``[N]`` (e.g. metres), or the dict
            returned by :func:`~org_pyg.eval.metrics.pose_errors` (its
            ``"translation"`` entry is used).
        path: where to write the figure (PNG unless the extension says otherwise).
        title: figure title.
        three_d: 3D axes instead of the top view.
        axes: ``(i, j)`` world axes of the top view, e.g. ``(0, 1)`` for x–y.
        error_label: colour bar label.
        error_range: ``(low, high)`` error of the colour scale's ends (default: the
            smallest and largest error of this plot).
        figsize, dpi: figure size in inches and resolution.

    Returns:
        the :class:`~matplotlib.figure.Figure`.
    """
    gt = _numpy(gt_t, "gt_t")
    pred = _numpy(pred_t, "pred_t")
    if gt.ndim != 2 or gt.shape[1] != 3:
        raise ValueError(f"gt_t must have shape [N, 3], got {gt.shape}")
    if pred.shape != gt.shape:
        raise ValueError(f"pred_t must have the shape of gt_t {gt.shape}, got {pred.shape}")
    err = _error_values(errors, len(gt))
    ok = np.all(np.isfinite(pred), axis=1)
    if axes is None:
        axes = _top_view_axes(gt)
    else:
        axes = tuple(int(a) for a in axes)
        if len(axes) != 2 or not all(0 <= a < 3 for a in axes) or axes[0] == axes[1]:
            raise ValueError(f"axes must be two different indices out of 0, 1, 2; got {axes}")

    norm, extend = None, "neither"
    if err is not None:
        from matplotlib.colors import Normalize

        lo, hi = _colour_range(err[ok], error_range)
        norm = Normalize(lo, hi)
        e = err[ok][np.isfinite(err[ok])]
        below, above = bool(e.size and e.min() < lo), bool(e.size and e.max() > hi)
        extend = {(False, False): "neither", (True, False): "min", (False, True): "max",
                  (True, True): "both"}[(below, above)]
    dims = (0, 1, 2) if three_d else axes
    segments = np.stack([pred[ok][:, dims], gt[ok][:, dims]], axis=1)  # [n, 2, d]
    seg_style = dict(lw=0.6, alpha=0.5, label="error (to ground truth)")
    if err is None:
        seg_style["colors"] = "red"
    else:
        seg_style.update(cmap="viridis", norm=norm, array=err[ok])

    fig = _new_figure(figsize, dpi)
    if three_d:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        ax = fig.add_subplot(1, 1, 1, projection="3d")
        ax.plot(gt[:, 0], gt[:, 1], gt[:, 2], color="black", lw=1.2, label="ground truth")
        ax.add_collection(Line3DCollection(segments, **seg_style))
        if err is None:
            ax.plot(pred[ok, 0], pred[ok, 1], pred[ok, 2], color="red", lw=1.0,
                    label="prediction")
        else:
            sc = ax.scatter(pred[ok, 0], pred[ok, 1], pred[ok, 2], c=err[ok], cmap="viridis",
                            norm=norm, s=6, label="prediction")
            fig.colorbar(sc, ax=ax, label=error_label, shrink=0.7, pad=0.12, extend=extend)
        pts = np.concatenate([gt, pred[ok]])
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts):
            span = np.ptp(pts, axis=0)
            ax.set_box_aspect(np.maximum(span, 0.05 * max(span.max(), 1e-9)))  # equal scale
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
    else:
        from matplotlib.collections import LineCollection

        i, j = axes
        ax = fig.add_subplot(1, 1, 1)
        ax.plot(gt[:, i], gt[:, j], color="black", lw=1.2, label="ground truth")
        ax.add_collection(LineCollection(segments, zorder=2, **seg_style))
        if err is None:
            ax.plot(pred[ok, i], pred[ok, j], color="red", lw=1.0, label="prediction")
        else:
            sc = ax.scatter(pred[ok, i], pred[ok, j], c=err[ok], cmap="viridis", norm=norm,
                            s=6, label="prediction", zorder=3)
            fig.colorbar(sc, ax=ax, label=error_label, extend=extend)
        ax.set_xlabel(f"{_AXIS_NAMES[i]} (m)")
        ax.set_ylabel(f"{_AXIS_NAMES[j]} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="best", fontsize="small")
    if title:
        ax.set_title(title)
    if path is not None:
        save_figure(fig, path)
    return fig


# ---------------------------------------------------------------------------
# Object graphs (Fig. 5)
# ---------------------------------------------------------------------------
_BOX_FORMATS = ("cxcywh_norm", "cxcywh", "xyxy")


def _image_array(image, image_size) -> np.ndarray:
    if image is None:
        if image_size is None:
            raise ValueError("plot_object_graph: pass an image or image_size=(width, height)")
        w, h = (int(v) for v in image_size)
        return np.full((h, w, 3), 255, dtype=np.uint8)
    img = _numpy(image, "image", dtype=None) if not isinstance(image, np.ndarray) else image
    img = np.asarray(img)
    if img.ndim == 3 and img.shape[0] in (1, 3) and img.shape[-1] not in (1, 3, 4):
        img = np.moveaxis(img, 0, -1)  # [C, H, W] tensor layout
    if img.ndim == 3 and img.shape[-1] == 1:
        img = img[..., 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[-1] not in (3, 4)):
        raise ValueError(f"image must be [H, W], [H, W, 3] (RGB) or [3, H, W], got shape "
                         f"{img.shape}")
    if img.dtype.kind == "f":
        img = np.clip(img, 0.0, 1.0 if img.max() <= 1.0 else 255.0)
        if img.max() > 1.0:
            img = img / 255.0
    return img


def _boxes_xyxy(boxes, box_format: str, width: int, height: int) -> np.ndarray:
    b = _numpy(boxes, "boxes")
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"boxes must have shape [n, 4], got {b.shape}")
    if box_format == "xyxy":
        return b.copy()
    if box_format == "cxcywh_norm":
        b = b * np.array([width, height, width, height], dtype=np.float64)
    elif box_format != "cxcywh":
        raise ValueError(f"box_format must be one of {_BOX_FORMATS}, got {box_format!r}")
    cx, cy, w, h = b.T
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)


def _neighbours_of(node: int, n: int, edges, flow: str, distances, layout=None):
    """Neighbour indices of ``node`` (self loops and padding dropped) and, when
    ``distances`` is given, their distances."""
    if hasattr(edges, "index") and hasattr(edges, "mask"):  # NeighborTable
        idx = _numpy(edges.index, "edges.index", dtype=np.int64)
        mask = _numpy(edges.mask, "edges.mask", dtype=bool)
        table, mask = idx, mask
    else:
        e = _numpy(edges, "edges", dtype=np.int64)
        table = mask = None
        if layout is None:
            if e.ndim == 2 and e.shape[0] == n and (n != 2 or e.shape[1] != 2):
                layout = "table"
            else:
                layout = "edge_index"
        if layout == "table":
            if e.ndim != 2:
                raise ValueError(f"edges: a neighbour table must be [n, k], got {e.shape}")
            table, mask = e, e >= 0
        elif layout == "edge_index":
            if e.ndim != 2 or e.shape[0] != 2:
                raise ValueError(f"edges must be an edge_index [2, E], a neighbour table "
                                 f"[n, k] or a NeighborTable; got shape {e.shape}")
        else:
            raise ValueError(f"edge_layout must be 'edge_index', 'table' or None, got "
                             f"{layout!r}")
    d = None if distances is None else _numpy(distances, "distances")
    if table is not None:
        if table.shape[0] != n:
            raise ValueError(f"edges: neighbour table has {table.shape[0]} rows for {n} boxes")
        keep = mask[node] & (table[node] != node)
        nb = table[node][keep]
        if d is not None:
            if d.shape != table.shape:
                raise ValueError(f"distances must have the table's shape {table.shape}, got "
                                 f"{d.shape}")
            d = d[node][keep]
    else:
        if flow == "source_to_target":  # edge_index[1] is the node, [0] its neighbours
            centre, other = e[1], e[0]
        elif flow == "target_to_source":
            centre, other = e[0], e[1]
        else:
            raise ValueError(f"flow must be 'source_to_target' or 'target_to_source', got "
                             f"{flow!r}")
        sel = (centre == node) & (other != node)
        nb = other[sel]
        if d is not None:
            if d.shape != (e.shape[1],):
                raise ValueError(f"distances must have one value per edge ({e.shape[1]}), got "
                                 f"shape {d.shape}")
            d = d[sel]
    if nb.size and (nb.min() < 0 or nb.max() >= n):
        raise ValueError(f"edges: neighbour index out of range for {n} boxes")
    nb, first = np.unique(nb, return_index=True)  # duplicates (padding) drawn once
    return nb, (None if d is None else d[first])


def plot_object_graph(image, boxes, edges, node: Optional[int] = None,
                      path: Optional[PathLike] = None, *, box_format: str = "cxcywh_norm",
                      labels: Optional[Sequence[str]] = None, distances=None,
                      flow: str = "source_to_target", edge_layout: Optional[str] = None,
                      image_size=None,
                      title: Optional[str] = None, caption: Optional[str] = None,
                      legend: bool = True, cmap: str = "Reds",
                      dpi: int = 100) -> Figure:
    r"""Detections drawn on the image with the kNN edges of one node, darker (and
    thicker) for nearer neighbours, as in the paper's Fig. 5.

    The image keeps its pixel size; the title goes in a band above it, the legend
    (the highlighted node, the other detections, the nearest and farthest edge) and
    the caption in a band below, each as tall as its text (with a legend or caption
    the figure is at least 360 px wide, the image centred).

    Args:
        image: the frame, ``[H, W, 3]`` RGB (uint8 or float in ``[0, 1]``),
            ``[H, W]`` grey or a ``[3, H, W]`` tensor; ``None`` for a white canvas
            of ``image_size``.
        boxes: ``[n, 4]`` boxes; by default the library's ``cx, cy, w, h``
            normalised by the image width / height (``Detections.boxes``). A
            :class:`~org_pyg.data.detections.Detections` record is accepted too
            (its boxes and class names are used).
        edges: the graph, one of: ``edge_index [2, E]`` (PyG layout, see
            ``flow``); a neighbour table ``[n, k]`` of indices, row ``i`` the
            neighbours of ``i`` (negative entries are padding); or a
            :class:`~org_pyg.nn.NeighborTable`. Self loops are not drawn.
        node: the node whose edges are drawn; default the largest box.
        path: where to write the figure (PNG unless the extension says otherwise).
        box_format: ``"cxcywh_norm"`` (default), ``"cxcywh"`` or ``"xyxy"`` in
            pixels.
        labels: a name per box, written above it (default: the Detections' class
            names, if given).
        distances: optional distance per edge (``[E]`` or the table's ``[n, k]``),
            e.g. in the feature space the kNN was built in; by default the
            distance between box centres in pixels. Only the order matters.
        flow: for ``edge_index``: ``"source_to_target"`` (``edge_index[1]`` is the
            node, ``edge_index[0]`` its neighbours, as :func:`knn_graph` returns)
            or ``"target_to_source"``.
        edge_layout: ``"edge_index"`` or ``"table"`` to say how to read an array
            ``edges``; by default ``[n, k]`` with ``n`` boxes is a table and
            ``[2, E]`` an edge_index (a ``[2, 2]`` array with 2 boxes is read as
            an edge_index).
        image_size: ``(width, height)`` when ``image`` is ``None``.
        title: title above the image (wrapped to its width).
        caption: text under the legend, e.g. the space the kNN was built in.
        legend: draw the legend.
        cmap: colour map for the edges; nearest uses its dark end.
        dpi: resolution (the image is drawn at its pixel size at any ``dpi``; text
            sizes scale with it).

    Returns:
        the :class:`~matplotlib.figure.Figure`.
    """
    if hasattr(boxes, "boxes") and hasattr(boxes, "class_names"):  # Detections
        if labels is None:
            labels = list(boxes.class_names)
        if image is None and image_size is None:
            image_size = boxes.image_size
        boxes = boxes.boxes
    img = _image_array(image, image_size)
    h, w = img.shape[:2]
    xyxy = _boxes_xyxy(boxes, box_format, w, h)
    n = len(xyxy)
    if labels is not None and len(labels) != n:
        raise ValueError(f"labels has {len(labels)} entries for {n} boxes")
    centres = np.stack([(xyxy[:, 0] + xyxy[:, 2]) / 2, (xyxy[:, 1] + xyxy[:, 3]) / 2], 1)
    if n and node is None:
        node = int(np.argmax((xyxy[:, 2] - xyxy[:, 0]) * (xyxy[:, 3] - xyxy[:, 1])))
    if n and not (isinstance(node, (int, np.integer)) and 0 <= node < n):
        raise ValueError(f"node must be an index in 0..{n - 1}, got {node!r}")

    px_per_pt = dpi / 72.0
    framed = n > 0 and (legend or caption)
    fig_w = max(w, 64, _MIN_FRAMED_WIDTH if framed else 0)  # pixels
    fig = _new_figure((fig_w / dpi, max(h, 64) / dpi), dpi)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None, interpolation="nearest")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.axis("off")
    from matplotlib import colormaps
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    lw = max(1.0, min(w, h) / 200.0)
    for i, (x0, y0, x1, y1) in enumerate(xyxy):
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False,
                               edgecolor="yellow" if i == node else "deepskyblue",
                               lw=2 * lw if i == node else lw))
        if labels is not None:
            size = max(6, min(w, h) / 50)
            inside = y0 < 1.6 * size * px_per_pt  # no room above: inside the box's top
            ax.text(x0, y0, str(labels[i]), color="white", fontsize=size,
                    va="top" if inside else "bottom", ha="left", clip_on=True,
                    bbox=dict(facecolor="black", alpha=0.5, pad=1, lw=0))
    colours = colormaps[cmap]
    nb = np.zeros(0, dtype=np.int64)
    if n:
        nb, d = _neighbours_of(node, n, edges, flow, distances, edge_layout)
        if d is None:
            d = np.linalg.norm(centres[nb] - centres[node], axis=1)
        order = np.argsort(np.argsort(d, kind="stable"), kind="stable")  # 0 = nearest
        m = max(len(nb) - 1, 1)
        for j, rank in zip(nb, order):
            strength = 1.0 - 0.65 * rank / m  # nearest 1.0 (dark), farthest 0.35
            ax.plot([centres[node, 0], centres[j, 0]], [centres[node, 1], centres[j, 1]],
                    color=colours(strength), lw=lw * (1.0 + 2.0 * strength),
                    solid_capstyle="round", zorder=3)
        ax.scatter(centres[:, 0], centres[:, 1], s=(4 * lw) ** 2, c="deepskyblue", zorder=4)
        ax.scatter(centres[node:node + 1, 0], centres[node:node + 1, 1], s=(6 * lw) ** 2,
                   c="yellow", edgecolors="black", zorder=5)

    # Title above and legend / caption below the image, in bands of their measured
    # height, so that the image keeps its pixel size and no text is cut off.
    fs = max(7.0, min(fig_w, h) / 45.0)  # points
    pad = 0.5 * fs * px_per_pt  # pixels
    renderer = fig.canvas.get_renderer()
    top = 0.0
    if title:
        ax.set_title(_wrap(title, fig_w, fs, px_per_pt), fontsize=fs, pad=pad / px_per_pt)
        top = ax.title.get_window_extent(renderer).height + 2 * pad
    leg = cap = None
    leg_h = cap_h = 0.0
    if n and legend:
        name = f"{labels[node]} (box {node})" if labels is not None else f"box {node}"
        handles = [Line2D([], [], ls="none", marker="o", markersize=1.5 * fs,
                          markerfacecolor="yellow", markeredgecolor="black",
                          label=f"{name}: the node whose edges are drawn"),
                   Line2D([], [], ls="none", marker="s", markersize=1.2 * fs,
                          markerfacecolor="none", markeredgecolor="deepskyblue",
                          label="the other detections")]
        if len(nb):
            how = "" if distances is not None else " (box centres, in pixels)"
            handles += [Line2D([], [], color=colours(1.0), lw=3 * lw,
                               label=f"edge to its nearest neighbour{how}: dark, thick")]
        if len(nb) > 1:
            handles += [Line2D([], [], color=colours(0.35), lw=1.7 * lw,
                               label="edge to its farthest neighbour: light, thin")]
        for ncol in (2, 1):
            if leg is not None:
                leg.remove()
            leg = fig.legend(handles=handles, loc="upper center", ncol=ncol, fontsize=fs,
                             frameon=False, handlelength=2.0, columnspacing=1.2)
            if leg.get_window_extent(renderer).width <= fig_w - 2 * pad:
                break
        leg_h = leg.get_window_extent(renderer).height
    if n and caption:
        cap = fig.text(0.5, 0.0, _wrap(caption, fig_w - 2 * pad, 0.9 * fs, px_per_pt),
                       ha="center", va="top", fontsize=0.9 * fs)
        cap_h = cap.get_window_extent(renderer).height + pad
    bottom = leg_h + cap_h + (2 * pad if leg is not None or cap is not None else 0.0)
    fig_h = max(h, 64) + top + bottom
    fig.set_size_inches(fig_w / dpi, fig_h / dpi)
    ax.set_position(((fig_w - w) / 2 / fig_w, bottom / fig_h, w / fig_w, h / fig_h))
    if leg is not None:
        leg.set_bbox_to_anchor((0.5, (bottom - pad) / fig_h), transform=fig.transFigure)
    if cap is not None:
        cap.set_position((0.5, (bottom - pad - leg_h - (pad if leg is not None else 0.0))
                          / fig_h))
    if path is not None:
        path = Path(path)
        if not path.suffix:
            path = path.with_suffix(".png")
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)  # no tight bbox: keep the image's pixel size
    return fig


#: Width in pixels of an object graph figure with a legend or caption, at least.
_MIN_FRAMED_WIDTH = 360


def _wrap(text: str, width_px: float, fontsize: float, px_per_pt: float) -> str:
    """``text`` broken into lines that fit ``width_px`` (an average glyph is about
    0.55 em wide)."""
    import textwrap

    chars = max(12, int(width_px / (0.55 * fontsize * px_per_pt)))
    return "\n".join(textwrap.fill(part, chars) for part in str(text).split("\n"))


# ---------------------------------------------------------------------------
# Error CDFs
# ---------------------------------------------------------------------------
_KIND_LABELS = {"translation": "translation error (m)", "rotation": "rotation error (°)",
                "dcre": "DCRE"}


def plot_error_cdf(errors: Mapping[str, object], kind: str = "translation",
                   path: Optional[PathLike] = None, *, max_error: Optional[float] = None,
                   log_x: bool = False, title: Optional[str] = None,
                   thresholds: Sequence[float] = (),
                   figsize: Tuple[float, float] = (6.0, 4.0), dpi: int = 100) -> Figure:
    r"""Cumulative distribution of per-frame errors of several models on one axis.

    The curve of a model is the fraction of **all** its frames with an error at
    most ``x``; missing frames (NaN) never count, so such a curve stays below 1.

    Args:
        errors: ``{model name: errors}``, each either the dict returned by
            :func:`~org_pyg.eval.metrics.pose_errors` (its ``kind`` entry is used)
            or a 1-d array ``[N]`` of that kind of error.
        kind: ``"translation"`` (metres), ``"rotation"`` (degrees), ``"dcre"``, or
            any key of the dicts passed.
        path: where to write the figure (PNG unless the extension says otherwise).
        max_error: right end of the x axis (default: the largest finite error).
        log_x: logarithmic x axis.
        title: axes title.
        thresholds: x values marked with dotted vertical lines (e.g. ``(0.05, 0.15)``
            for DCRE).
        figsize, dpi: figure size in inches and resolution.

    Returns:
        the :class:`~matplotlib.figure.Figure`.
    """
    if not isinstance(errors, Mapping) or not errors:
        raise ValueError("errors must be a non-empty dict {model name: errors}")
    fig = _new_figure(figsize, dpi)
    ax = fig.add_subplot(1, 1, 1)
    top = 0.0
    for name, err in errors.items():
        if isinstance(err, Mapping):
            if kind not in err:
                raise KeyError(f"errors[{name!r}] has no {kind!r} entry (keys: {sorted(err)})")
            err = err[kind]
        e = _numpy(err, f"errors[{name!r}]").reshape(-1)
        n = e.size
        finite = np.sort(e[np.isfinite(e)])
        if finite.size:
            top = max(top, float(finite[-1]))
        frac = np.arange(1, finite.size + 1) / max(n, 1)
        xs = np.concatenate([[0.0 if not log_x else (finite[0] if finite.size else 1.0)],
                             finite])
        ys = np.concatenate([[0.0], frac])
        ax.step(xs, ys, where="post", label=f"{name} (n={n})")
    for th in thresholds:
        ax.axvline(th, color="gray", ls=":", lw=1)
    if log_x:
        ax.set_xscale("log")
    if max_error is not None:
        ax.set_xlim(right=max_error)
    elif top > 0:
        ax.set_xlim(right=top)
    if not log_x:
        ax.set_xlim(left=0.0)
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel(_KIND_LABELS.get(kind, kind))
    ax.set_ylabel("fraction of frames")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.legend(loc="lower right", fontsize="small")
    if title:
        ax.set_title(title)
    if path is not None:
        save_figure(fig, path)
    return fig


# ---------------------------------------------------------------------------
# Training curves
# ---------------------------------------------------------------------------
def read_metrics_log(path: PathLike) -> list:
    r"""The records of a run's ``metrics.jsonl`` (written by the training loop: one
    JSON object per line with an ``event`` of ``start``, ``step``, ``epoch``,
    ``val``, ``checkpoint``, ``resume``, ``interrupted``, ``end`` ...), in order.

    After a ``resume`` at step ``s``, the records of steps after ``s`` written
    before it are dropped: the resumed run trained those steps again. A last line
    cut short (a run killed while writing) is left out.

    Args:
        path: the file, or the run folder holding it.

    Raises:
        DataFileError: a line other than the last is not a JSON object.
    """
    import json

    from .._errors import DataFileError

    path = Path(path)
    if path.is_dir():
        path = path / "metrics.jsonl"
    lines = path.read_text(encoding="utf-8").splitlines()
    records = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict):
                raise ValueError("not a JSON object")
        except ValueError as e:
            if i == len(lines) - 1:
                break
            raise DataFileError(f"{path}: line {i + 1} is not a metrics record ({e})") from None
        if rec.get("event") == "resume" and "step" in rec:
            records = [r for r in records if r.get("step", -1) <= rec["step"]]
        records.append(rec)
    return records


def plot_training_curves(records, path: Optional[PathLike] = None, *,
                         title: Optional[str] = None,
                         figsize: Tuple[float, float] = (10.0, 4.0), dpi: int = 100) -> Figure:
    r"""Training loss and validation error of a run against the optimiser step.

    Left: the loss of the logged steps (``step`` records, every ``log_every``
    steps; thin) and each epoch's mean (``epoch`` records; dots). Right: the
    validation split's median translation error (m, left axis) and median rotation
    error (°, right axis) of the ``val`` records; a run without validation
    (``val_every: 0``) says so there.

    Args:
        records: the run folder, its ``metrics.jsonl``, or the records
            (:func:`read_metrics_log`).
        path: where to write the figure (PNG unless the extension says otherwise).
        title: figure title.
        figsize, dpi: figure size in inches and resolution.

    Returns:
        the :class:`~matplotlib.figure.Figure`.

    Raises:
        ValueError: there is no ``step``, ``epoch`` or ``val`` record.
    """
    source = None
    if isinstance(records, (str, os.PathLike)):
        source = records
        records = read_metrics_log(records)

    def series(event, key):
        pts = [(r["step"], r[key]) for r in records
               if r.get("event") == event and "step" in r and isinstance(r.get(key), (int, float))]
        return np.array(pts, dtype=np.float64).reshape(-1, 2)

    steps, epochs = series("step", "loss"), series("epoch", "loss")
    val_t, val_r = series("val", "median_translation"), series("val", "median_rotation")
    if not (len(steps) or len(epochs) or len(val_t) or len(val_r)):
        where = f"{source}: " if source is not None else ""
        raise ValueError(f"{where}no step, epoch or val records to plot")

    fig = _new_figure(figsize, dpi)
    loss_ax, val_ax = fig.subplots(1, 2)
    if len(steps):
        loss_ax.plot(steps[:, 0], steps[:, 1], color="C0", lw=0.8, alpha=0.6,
                     label="logged steps")
    if len(epochs):
        loss_ax.plot(epochs[:, 0], epochs[:, 1], color="C0", marker="o", ms=3, lw=1.5,
                     label="epoch mean")
    loss_ax.set_title("training loss")
    loss_ax.set_xlabel("optimiser step")
    loss_ax.set_ylabel("loss")
    loss_ax.grid(True, lw=0.3, alpha=0.5)
    if len(steps) or len(epochs):
        loss_ax.legend(loc="upper right", fontsize="small")

    val_ax.set_title("validation error (median)")
    val_ax.set_xlabel("optimiser step")
    val_ax.grid(True, lw=0.3, alpha=0.5)
    if len(val_t) or len(val_r):
        lines = []
        if len(val_t):
            lines += val_ax.plot(val_t[:, 0], val_t[:, 1], color="C2", marker="o", ms=3,
                                 label="translation (m)")
        val_ax.set_ylabel("translation (m)")
        if len(val_r):
            rot_ax = val_ax.twinx()
            lines += rot_ax.plot(val_r[:, 0], val_r[:, 1], color="C3", marker="s", ms=3,
                                 label="rotation (°)")
            rot_ax.set_ylabel("rotation (°)")
        val_ax.legend(handles=lines, loc="upper right", fontsize="small")
    else:
        val_ax.text(0.5, 0.5, "no validation records\n(val_every: 0)", ha="center",
                    va="center", transform=val_ax.transAxes, color="gray")
        val_ax.set_xticks([])
        val_ax.set_yticks([])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    if path is not None:
        save_figure(fig, path)
    return fig

