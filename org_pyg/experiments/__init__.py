"""Experiments, the top layer: evaluation from a configuration and a checkpoint
(:mod:`.evaluate`), poses of new images (:mod:`.localize`), the ablation grid
(:mod:`.ablate`), the demo (:mod:`.demo`) and the command-line commands
(:mod:`.commands`). Names load on first use."""
from .._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, ("evaluate", "ablate", "demo", "commands",
                                                 "localize"), {
    "load_trained_model": "evaluate", "run_ablation": "ablate",
    "Localizer": "localize", "localize_folder": "localize", "write_poses": "localize",
    "default_grid": "ablate", "Cell": "ablate", "AblationError": "ablate",
})
