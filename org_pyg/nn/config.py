"""The typed ORG configuration, :class:`ORGConfig` (defined in the torch-free
:mod:`org_pyg._org_config`, so that training configurations load without torch)."""
from .._org_config import (AUTO_CLASSES, DEFAULT_ORG_CHANNELS, ORG_AGGRS,  # noqa: F401
                           ORGConfig)

__all__ = ["ORGConfig", "ORG_AGGRS", "AUTO_CLASSES", "DEFAULT_ORG_CHANNELS"]
