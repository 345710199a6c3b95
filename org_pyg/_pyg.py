"""``torch_geometric``, imported once without two import-time warnings that do not
concern this package's users: PyG 2.8 scripts functions at import time, which
torch 2.14 deprecates, and it notes that it no longer needs torch-cluster (which
this package may use as an accelerator). Package facades whose modules use PyG
import this module first."""
import warnings

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r"`torch.jit.script` is deprecated",
                            category=FutureWarning)
    warnings.filterwarnings("ignore", message=r"'torch-cluster' is no longer necessary",
                            category=DeprecationWarning)
    import torch_geometric  # noqa: F401
