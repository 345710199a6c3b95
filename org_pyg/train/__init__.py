"""Training: YAML configurations (:mod:`.config`), the objects built from them
(:mod:`.builders`), the loop with checkpoints and ``torchrun`` support
(:mod:`.engine`, :mod:`.checkpoint`, :mod:`.ddp`), the allocator's setting for
training processes (:mod:`.malloc`) and the start of a training worker process
(:mod:`.workers`). Names load on first use."""
from .._lazy import attach

__getattr__, __dir__, __all__ = attach(
    __name__, ("config", "builders", "engine", "checkpoint", "ddp"), {
        "TrainConfig": "config", "ConfigError": "config", "load_config": "config",
        "apply_overrides": "config", "dump_config": "config", "CheckpointError": "checkpoint",
        "load_checkpoint": "checkpoint", "save_checkpoint": "checkpoint",
        "Trainer": "engine", "train": "engine", "keep_freed_memory": "malloc"})
