"""Camera pose regression: the PoseNet and MapNet losses, and the PoseNet, MapNet
and ORG models (pose geometry is :mod:`org_pyg.geometry`). Names load on first use."""
from .._lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, ("losses", "models"), {
    "PoseNet": "models", "MapNet": "models", "ORGPoseNet": "models", "ORGMapNet": "models",
    "ORGOnly": "models", "build_model": "models", "register_model": "models",
    "MODELS": "models", "PoseNetCriterion": "losses", "MapNetCriterion": "losses",
    "param_groups": "losses",
})
