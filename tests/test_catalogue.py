"""The model catalogue is torch-free and agrees with the model classes; loading a
configuration imports neither torch nor PyG."""
import subprocess
import sys

import pytest

from org_pyg import _catalogue


def test_the_catalogue_agrees_with_the_classes():
    from org_pyg.pose.models import MODELS, model_kind

    assert sorted(_catalogue.BUILTIN_MODELS) == sorted(MODELS)
    for name, cls in MODELS.items():
        assert _catalogue.kind_of(name) == model_kind(cls), name
    with pytest.raises(ValueError, match="unknown model 'nonet'; choose one of"):
        _catalogue.kind_of("nonet")


def test_a_registered_model_joins_the_catalogue():
    import torch

    from org_pyg.pose.models import register_model, unregister_model

    register_model("catalogued", takes_images=False, takes_graphs=True)(torch.nn.Identity)
    try:
        assert "catalogued" in _catalogue.model_names()
        assert _catalogue.kind_of("Catalogued").takes_graphs
        assert not _catalogue.is_builtin("catalogued")
    finally:
        unregister_model("catalogued")
        for attr in ("takes_images", "takes_graphs"):
            delattr(torch.nn.Identity, attr)
    assert "catalogued" not in _catalogue.model_names()


def test_load_config_imports_no_torch():
    code = ("import sys\n"
            "from org_pyg.train.config import load_config\n"
            "cfg = load_config('synthetic/orgposenet', ['model.org.k=3'])\n"
            "assert cfg.model.org.k == 3\n"
            "heavy = [m for m in ('torch', 'torchvision', 'torch_geometric') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
