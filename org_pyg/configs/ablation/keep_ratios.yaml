# A finer sweep of the test-time keep ratio than Table IV's 0.2 / 0.6 / 0.8 / 1.0.
# Every cell only sets eval.* fields, so `org-pyg ablate` trains the base config once
# and evaluates its checkpoint with a fraction of the detections dropped per frame
# (KeepRatio, seeded by eval.keep_ratio_seed).
#   org-pyg ablate --config synthetic/orgposenet \
#       --grid ablation/keep_ratios --out runs/ablation/keep_ratios
# Each cell: name (folder under <out>/cells), group and label (its table row), set
# (overrides in --set syntax). The base cell takes no overrides; listed here, it gets
# its row in the sweep (otherwise it is added first, in a group of its own).
cells:
  - {name: base, group: Objects detected, label: keep ratio = 1 (base)}
  - {name: keep0, group: Objects detected, label: keep ratio = 0 (no objects), set: [eval.keep_ratio=0.0]}
  - {name: keep0.1, group: Objects detected, label: keep ratio = 0.1, set: [eval.keep_ratio=0.1]}
  - {name: keep0.2, group: Objects detected, label: keep ratio = 0.2, set: [eval.keep_ratio=0.2]}
  - {name: keep0.4, group: Objects detected, label: keep ratio = 0.4, set: [eval.keep_ratio=0.4]}
  - {name: keep0.6, group: Objects detected, label: keep ratio = 0.6, set: [eval.keep_ratio=0.6]}
  - {name: keep0.8, group: Objects detected, label: keep ratio = 0.8, set: [eval.keep_ratio=0.8]}
  - {name: keep0.9, group: Objects detected, label: keep ratio = 0.9, set: [eval.keep_ratio=0.9]}
