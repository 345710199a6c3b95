r"""The paper's ablation grid (Table IV of "Objects Matter") from one base config,
behind the ``org-pyg ablate`` command (:mod:`org_pyg.experiments.ablate`).

``org-pyg ablate --config BASE.yaml --out DIR [--set KEY=VALUE ...] [--cells a,b]``
derives a grid of *cells* from the base configuration. Each cell is a named list
of overrides in ``--set`` syntax, applied after the command line's own ``--set``
overrides; the cell is trained (unless it only changes test-time settings),
evaluated on ``dataset.test_split``, and the median / mean errors of all cells go
into ``DIR/ablation.md`` (a Markdown table laid out like Table IV) and
``DIR/ablation.json``.

The default grid, for a base with ``L`` relation layers, ``k`` neighbours, ``max``
aggregation and dynamic graphs (the paper's ORGPoseNet / ORGMapNet):

* ``base``: no overrides (the reference row; always run);
* ``layers0``: the image-only network (``model.name=posenet`` / ``mapnet`` with the
  ``model.kwargs`` that network accepts, and ``model.org={}`` if the base changes
  the ORG settings), the paper's "0 (MapNet)" row; for an ``orgonly`` base
  ``model.org.layers=0``;
* ``layers1`` ... ``layers4``: ``model.org.layers=n`` (every ``n`` in 1–4 but ``L``);
* ``k3``: ``model.org.k=3`` (``k5`` if the base already has ``k = 3``);
* ``aggr_sum``: ``model.org.aggr=sum`` (``aggr_max`` if the base sums);
* ``static``: ``model.org.dynamic=false`` (``dynamic`` if the base is static);
* ``keep0.2``, ``keep0.6``, ``keep0.8``: ``eval.keep_ratio=r``, detections dropped at
  test time only;
* ``class_embedding``: ``model.org.class_encoding=embedding`` and
  ``model.org.num_classes=auto`` (counted from the dataset by
  :func:`org_pyg.train.builders.count_classes`), a learned class embedding instead
  of the class id as a number (``class_scalar`` if the base already embeds or
  one-hot encodes the classes);
* ``pixel_boxes``: ``dataset.box_units=pixels``, boxes in pixels of the detection
  image (``cx, cy, w, h`` times its width / height, clipped to it; close to, not
  the same as, the authors' unclipped ``[cy, cx, h, w]`` in pixels of a frame
  stretched to 341 px wide, RIO10 455 px tall) instead of normalised, for every
  split (``normalized_boxes`` if the base uses pixels).

The base row stands for ``L`` layers and for keep ratio 1.0 (as in the paper). The
ORG settings all live in the base's ``model.org`` block
(:class:`~org_pyg.nn.ORGConfig`), the one place a cell overrides them.

Every cell is a plain configuration: its ``cell.json`` and its run's
``config.yaml`` hold everything the run was trained with, so ``org-pyg eval
--config <cell>/run/config.yaml`` rebuilds the same model and inputs. (The former
``ablate.boxes`` / ``ablate.class_encoding`` / ``ablate.num_classes`` keys are
refused with the name of the config field that replaced them.)

A cell whose overrides all lie under ``eval.`` (the keep ratios) is not trained: it
evaluates the base cell's checkpoint. Every cell keeps the base's ``seed`` (and
``eval.keep_ratio_seed``), so cells differ only by their overrides.

Layout of ``DIR``::

    ablation.md, ablation.json   the table and all results (rewritten after each cell)
    cells/<name>/cell.json       the cell: overrides and resolved config (written first)
    cells/<name>/run/            the training run (checkpoints/, metrics.jsonl, ...)
    cells/<name>/trained.json    written when its training has finished
    cells/<name>/eval/           the evaluation report (metrics.json, errors.json, ...)
    cells/<name>/result.json     written atomically when the cell is finished

Resuming: a cell with ``result.json`` is skipped; one with ``trained.json`` is only
evaluated; one with a checkpoint resumes training from it (see
:mod:`org_pyg.train.engine`); the others start afresh. A cell folder whose
``cell.json`` records a different configuration is an error (use another ``--out``
or delete the folder), so a result is never reused for other settings. Settings
that do not change the results (``output``, ``device``, ``progress``,
``num_workers``, ``log_every``, ``checkpoint_every``, ``eval.plot``,
``eval.batch_size`` and the DCRE settings ``eval.dcre*``, which the table does not
show) are not compared. Nor is the code: ``result.json`` records the source
digest of the code that produced it (``code``), and a skipped cell that other code
trained is said so in the log.

A custom grid: ``--grid FILE.yaml`` with a list of cells, each
``{name: ..., group: ..., label: ..., set: [KEY=VALUE, ...]}``; the ``base`` cell
(no overrides) is added when missing.

Modules: :mod:`.grid` (the cells, each cell's configuration and fingerprint),
:mod:`.runner` (resolving, resuming, training and evaluating the cells,
:func:`~.runner.run_ablation`), :mod:`.table` (``ablation.md`` and
``ablation.json``). Names load on first use.
"""

from ..._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, ("grid", "runner", "table"), {
    "Cell": "grid", "AblationError": "grid", "default_grid": "grid", "load_grid": "grid",
    "select_cells": "grid", "cell_config": "grid", "fingerprint": "grid",
    "BASE_CELL": "grid", "REPLACED_KEYS": "grid", "KEEP_RATIOS": "grid",
    "LAYER_COUNTS": "grid", "COSMETIC_KEYS": "grid",
    "ORG_KEY": "grid", "run_ablation": "runner", "format_table": "table",
    "table_rows": "table", "COLUMNS": "table",
})
