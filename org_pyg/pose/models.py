r"""Absolute pose regression networks: PoseNet and MapNet (Brahmbhatt et al., 2018),
ORGPoseNet and ORGMapNet (Qiao et al.) and ORGOnly, plus a registry of named models.

Every model predicts, per image, the 6-vector ``[t, r]``: ``t`` the camera-to-world
translation (in the units of the training targets, usually standardised metres) and
``r`` the MapNet log quaternion (radians, half the rotation angle in norm).
Backbones are torchvision ResNets built with random weights; ImageNet (or any other)
weights come from a local state-dict file, never from the network.

Every model is called the same way, ``model(images, graphs)``, and says what it
takes through class attributes (:class:`PoseRegressor`), which training and
evaluation read instead of model names; :func:`model_kind` reads them for a model,
a class or a registered name.
"""
from __future__ import annotations

import math
import os
import pickle
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import torch
import torchvision
from torch import Tensor
from .. import _catalogue
from .. import _pyg  # noqa: F401  (quiets torch_geometric's import first)
from .._catalogue import TRUNK_STAGES, ModelKind
from torch_geometric.data import Batch, Data

from org_pyg.nn import LinearBlock, ObjectRelationGraph, ORGConfig
from org_pyg.nn.config import DEFAULT_ORG_CHANNELS
from org_pyg.nn.blocks import ActSpec, NormSpec, make_act, make_norm
from org_pyg.pose.small_conv import use_small_output_convs

__all__ = [
    "ResNetTrunk", "ImageBranch", "PoseHead", "PoseRegressor", "ModelKind", "model_kind",
    "PoseNet", "ORGPoseNet", "ORGOnly", "MapNet", "ORGMapNet", "MODELS", "register_model",
    "build_model", "list_models", "unregister_model", "frame_network",
    "DEFAULT_ORG_CHANNELS", "graph_branch_of", "load_graph_branch_state",
    "start_from_graph_model", "start_from_image_model", "trunk_of", "freeze_trunk",
    "TRUNK_STAGES", "MOVED_ORG_ARGUMENTS",
]

BACKBONES = {
    "resnet18": (torchvision.models.resnet18, 512),
    "resnet34": (torchvision.models.resnet34, 512),
    "resnet50": (torchvision.models.resnet50, 2048),
}

#: The former ORG keyword arguments of the graph models and the
#: :class:`~org_pyg.nn.ORGConfig` field each became (``org=ORGConfig(...)``);
#: ``org_kwargs`` entries keep their names.
MOVED_ORG_ARGUMENTS: Dict[str, str] = {
    "org_layers": "layers", "org_channels": "channels", "in_channels": "in_channels",
    "fuse_channels": "fuse_channels", "k": "k", "aggr": "aggr", "dynamic": "dynamic",
    "graph_channels": "out_channels",
}

GraphsLike = Union[Batch, Data, Sequence[Data]]


def _init_new(module: torch.nn.Module) -> None:
    """Kaiming-normal weights and zero biases on every conv / linear layer."""
    for m in module.modules():
        if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear)):
            torch.nn.init.kaiming_normal_(m.weight)
            if m.bias is not None:
                torch.nn.init.zeros_(m.bias)


def load_backbone_weights(net: torch.nn.Module, path: Union[str, os.PathLike],
                          name: str) -> None:
    """Loads a local torchvision state dict into ``net``; the classifier (``fc.*``)
    may be absent. Raises :class:`ValueError` naming the file when it does not fit."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"backbone_weights: no such file {path!r}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # the weights-only unpickler refused an object
        raise ValueError(f"backbone_weights {path!r}: the file holds objects other than "
                         f"tensors, which are not loaded (nothing in it was run); save the "
                         f"network's state_dict() with torch.save") from None
    except Exception as exc:  # a file that is not a torch archive fails in many ways
        detail = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
        raise ValueError(f"backbone_weights {path!r}: not a readable torch state dict "
                         f"({type(exc).__name__}: {detail})") from None
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor)
                                              for v in state.values()):
        raise ValueError(f"backbone_weights {path!r}: expected a state dict of tensors "
                         f"for torchvision {name}, got {type(state).__name__}")
    own = net.state_dict()
    missing = [k for k in own if k not in state and not k.startswith("fc.")]
    unexpected = [k for k in state if k not in own]
    mismatched = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
                  for k in state if k in own and state[k].shape != own[k].shape]
    if missing or unexpected or mismatched:
        details = []
        for label, keys in (("missing keys", missing), ("unexpected keys", unexpected),
                            ("shape mismatches", mismatched)):
            if keys:
                shown = ", ".join(keys[:5]) + (" ..." if len(keys) > 5 else "")
                details.append(f"{len(keys)} {label} ({shown})")
        raise ValueError(f"backbone_weights {path!r} does not fit torchvision {name}: "
                         + "; ".join(details))
    net.load_state_dict(state, strict=False)


class ResNetTrunk(torch.nn.Module):
    r"""A torchvision ResNet up to ``layer4`` (no pooling, no classifier).

    Args:
        name (str): ``"resnet18"``, ``"resnet34"`` or ``"resnet50"``. (default: ``"resnet34"``)
        weights (str or PathLike, optional): local torchvision state dict of that
            network (e.g. ImageNet weights saved with ``torch.save(m.state_dict(), p)``);
            ``None`` keeps the random initialisation. Nothing is downloaded.

    Shapes:
        - **input:** :math:`(B, 3, H, W)`
        - **output:** :math:`(B, C, \lceil H/32\rceil, \lceil W/32\rceil)`, :math:`C`
          = ``out_channels`` (512 for ResNet-18/34, 2048 for ResNet-50)
    """

    def __init__(self, name: str = "resnet34", weights: Optional[Union[str, os.PathLike]] = None):
        super().__init__()
        if name not in BACKBONES:
            raise ValueError(f"backbone must be one of {sorted(BACKBONES)}, got {name!r}")
        factory, self.out_channels = BACKBONES[name]
        self.name = name
        net = factory(weights=None)
        if weights is not None:
            load_backbone_weights(net, weights, name)
        self.conv1, self.bn1, self.relu, self.maxpool = net.conv1, net.bn1, net.relu, net.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = (net.layer1, net.layer2,
                                                              net.layer3, net.layer4)
        use_small_output_convs(self)  # layer4 on small images trains faster on the CPU
        #: The stages (of :data:`TRUNK_STAGES`) that :meth:`freeze` froze: their
        #: parameters train no more, and ``train()`` leaves them in eval mode
        #: (BatchNorm on its running statistics).
        self.frozen_stages: Tuple[str, ...] = ()

    @property
    def frozen(self) -> bool:
        """Whether the whole trunk is frozen."""
        return len(self.frozen_stages) == len(TRUNK_STAGES)

    def stage(self, name: str) -> List[torch.nn.Module]:
        """The modules of stage ``name`` (:data:`TRUNK_STAGES`; ``stem`` is conv1 and bn1)."""
        if name not in TRUNK_STAGES:
            raise ValueError(f"a ResNet trunk's stages are {', '.join(TRUNK_STAGES)}; "
                             f"got {name!r}")
        return [self.conv1, self.bn1] if name == "stem" else [getattr(self, name)]

    def freeze(self, upto: str = "layer4") -> "ResNetTrunk":
        """Freezes the stages from the stem up to and including ``upto``
        (:data:`TRUNK_STAGES`; ``layer4``: the whole trunk). The later stages
        train on; the backward pass stops at the first of them. Freezing is not
        undone: a second call with an earlier stage keeps what the first froze."""
        self.stage(upto)  # checks the name
        stages = TRUNK_STAGES[:max(TRUNK_STAGES.index(upto) + 1, len(self.frozen_stages))]
        for name in stages:
            for module in self.stage(name):
                module.requires_grad_(False)
        self.frozen_stages = stages
        return self.train(self.training)

    def train(self, mode: bool = True) -> "ResNetTrunk":
        super().train(mode and not self.frozen)
        for name in self.frozen_stages:
            for module in self.stage(name):
                module.eval()
        return self

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() != 4 or x.size(1) != 3:
            raise ValueError(f"images must have shape [B, 3, H, W], got {tuple(x.shape)}")
        if self.training and x.size(0) * math.ceil(x.size(2) / 32) * math.ceil(x.size(3) / 32) < 2:
            raise ValueError(
                f"a training batch of {x.size(0)} image(s) of {x.size(2)}x{x.size(3)} px leaves a "
                f"single value per channel for the last BatchNorm of {self.name}; use a batch "
                f"of at least 2, images larger than 32 px, or call eval()")
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def extra_repr(self) -> str:
        return f"name={self.name!r}, out_channels={self.out_channels}"


class PoseHead(torch.nn.Module):
    r"""The ORG pose regression head: Linear → norm → act → dropout → two
    ``Linear(hidden, 3)`` heads for translation and log quaternion.

    Args:
        in_channels (int): input width. (default: ``2048``)
        hidden_channels (int): hidden width. (default: ``512``)
        dropout (float): dropout rate after the hidden layer. (default: ``0.5``)
        norm, act: see :class:`~org_pyg.nn.LinearBlock`.

    Shapes:
        - **input:** :math:`(B, F_{in})`
        - **output:** :math:`(B, 6)` as ``[t, r]``
    """

    def __init__(self, in_channels: int = 2048, hidden_channels: int = 512,
                 dropout: float = 0.5, norm: NormSpec = "batch_norm",
                 act: ActSpec = "leaky_relu"):
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.fc = LinearBlock(in_channels, hidden_channels, norm=norm, act=act)
        self.dropout = torch.nn.Dropout(dropout)
        self.fc_t = torch.nn.Linear(hidden_channels, 3)
        self.fc_r = torch.nn.Linear(hidden_channels, 3)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.fc.reset_parameters()
        _init_new(self.fc_t)
        _init_new(self.fc_r)

    def forward(self, x: Tensor) -> Tensor:
        x = self.dropout(self.fc(x))
        return torch.cat([self.fc_t(x), self.fc_r(x)], dim=-1)


class ImageBranch(torch.nn.Module):
    r"""The image branch of ORGPoseNet,

    .. math::
        \mathbf{f} = \sigma(\mathrm{N}(\mathrm{Conv}_{3\times 3}(\mathrm{ResNet}(I)))),
        \qquad \mathbf{x}_c = \sigma(\mathrm{N}(\mathbf{W}[\mathrm{avg}(\mathbf{f})
        \,\|\, \max(\mathbf{f})])).

    Args:
        backbone (str): ResNet name. (default: ``"resnet34"``)
        backbone_weights (str, optional): local state dict, see :class:`ResNetTrunk`.
        conv_channels (int): output width of the 3×3 conv. (default: ``512``)
        out_channels (int): width of :math:`\mathbf{x}_c`. (default: ``1024``)
        norm, act: norm and activation. (default: batch norm, LeakyReLU(0.2))

    Shapes:
        - **input:** :math:`(B, 3, H, W)`
        - **output:** :math:`(B, F_{out})`
    """

    def __init__(self, backbone: str = "resnet34", backbone_weights=None,
                 conv_channels: int = 512, out_channels: int = 1024,
                 norm: NormSpec = "batch_norm", act: ActSpec = "leaky_relu"):
        super().__init__()
        self.trunk = ResNetTrunk(backbone, backbone_weights)
        self.out_channels = out_channels
        use_norm = norm is not None and norm != "none"
        self.conv = torch.nn.Conv2d(self.trunk.out_channels, conv_channels, 3, padding=1,
                                    bias=not use_norm)
        # Spatial features need a 2-D norm; the named 1-D norms map onto it.
        if norm == "batch_norm":
            self.conv_norm = torch.nn.BatchNorm2d(conv_channels)
        elif not use_norm:
            self.conv_norm = torch.nn.Identity()
        elif norm == "layer_norm":
            self.conv_norm = torch.nn.GroupNorm(1, conv_channels)
        else:
            self.conv_norm = make_norm(norm, conv_channels)
        self.conv_act = make_act(act)
        self.fc = LinearBlock(2 * conv_channels, out_channels, norm=norm, act=act)
        _init_new(self.conv)

    def forward(self, images: Tensor) -> Tensor:
        f = self.conv_act(self.conv_norm(self.conv(self.trunk(images))))
        pooled = torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3))], dim=-1)
        return self.fc(pooled)


def _as_batch(graphs: GraphsLike, num_graphs: int, device: torch.device) -> Batch:
    if isinstance(graphs, (list, tuple)):
        graphs = Batch.from_data_list(list(graphs))
    if isinstance(graphs, Batch):
        n = graphs.num_graphs
    elif isinstance(graphs, Data):
        n = 1
    else:
        raise ValueError(f"graphs must be a torch_geometric Batch, a Data or a list of "
                         f"Data, got {type(graphs).__name__}")
    if n != num_graphs:
        raise ValueError(f"graphs must hold one graph per image: expected {num_graphs}, "
                         f"got {n}")
    return graphs.to(device)


class PoseRegressor(torch.nn.Module):
    r"""Base class of the pose networks: what a model takes, declared once as class
    attributes. A model registered with :func:`register_model` need not derive from
    it; :func:`model_kind` gives such a model the defaults below unless it sets the
    same attributes.

    Every model is called as ``model(images, graphs)`` and returns :math:`(B, 6)`
    (tuple models :math:`(B, S, 6)`); a model that does not read one of the two
    ignores it.

    Attributes:
        takes_images (bool): reads the images (``False``: datasets skip decoding
            them). (default: ``True``)
        takes_graphs (bool): reads the detection graphs (``False``: datasets skip
            reading detections unless required). (default: ``False``)
        takes_tuples (bool): trains on MapNet tuples, ``images`` :math:`(B, S, 3, H, W)`,
            with a multi-frame loss, and is evaluated per frame through
            :attr:`frame_network`. (default: ``False``)
        image_counterpart (str, optional): the registered name of the same network
            without the graph (the paper's "0 GNN layers" row). (default: ``None``)
    """

    takes_images: bool = True
    takes_graphs: bool = False
    takes_tuples: bool = False
    image_counterpart: Optional[str] = None

    @property
    def frame_network(self) -> torch.nn.Module:
        """The network run on single frames at test time (``self`` unless a tuple model)."""
        return self

    def backbone_parameters(self) -> Iterator[torch.nn.Parameter]:
        """The image backbone's parameters (trained at ``optim.backbone_lr``)."""
        return iter(())


def model_kind(model: Union[str, torch.nn.Module, Callable]) -> ModelKind:
    """The :class:`ModelKind` of a model, a model class or factory, or a registered
    name (case-insensitive, from the torch-free catalogue :mod:`org_pyg._catalogue`);
    a DDP wrapper is looked through."""
    if isinstance(model, str):
        return _catalogue.kind_of(model)
    model = getattr(model, "module", model) if isinstance(model, torch.nn.Module) else model
    return ModelKind(**{f: getattr(model, f, ModelKind.__dataclass_fields__[f].default)
                        for f in ModelKind.__dataclass_fields__})


def frame_network(model: torch.nn.Module) -> torch.nn.Module:
    """The single-frame network of a model: ``model`` itself, or a tuple model's
    per-frame network; a DDP wrapper is looked through."""
    inner = getattr(model, "module", model)
    return getattr(inner, "frame_network", inner)


def graph_branch_of(model: torch.nn.Module) -> torch.nn.Module:
    """The graph branch of a graph model (ORGPoseNet, ORGOnly, or the per-frame
    network of ORGMapNet); :class:`ValueError` for a model without one."""
    branch = getattr(frame_network(model), "graph_branch", None)
    if not isinstance(branch, torch.nn.Module):
        raise ValueError(f"{type(model).__name__} has no graph branch")
    return branch


def load_graph_branch_state(branch: torch.nn.Module, state: Dict[str, Tensor],
                            source: str = "state dict") -> None:
    """Loads the graph branch of a trained graph model into ``branch`` (e.g. to
    start an ORGPoseNet from a trained ORGOnly, as ``model.graph_weights`` does).

    Args:
        branch: the graph branch to fill (see :func:`graph_branch_of`).
        state: the ``state_dict()`` of an ORGOnly, ORGPoseNet or ORGMapNet (its
            ``graph_branch.*`` entries are used), or of the branch itself.
        source: what ``state`` came from, for error messages.

    Raises:
        ValueError: naming ``source`` when it holds no graph branch of this shape.
    """
    own = branch.state_dict()
    marker = "graph_branch."
    picked = {k[k.index(marker) + len(marker):]: v for k, v in state.items()
              if isinstance(k, str) and marker in k}
    if not picked:
        picked = dict(state)
    missing = [k for k in own if k not in picked]
    mismatched = [f"{k}: {tuple(picked[k].shape)} there, {tuple(own[k].shape)} here"
                  for k in own if k in picked and picked[k].shape != own[k].shape]
    if missing or mismatched:
        problem = (f"{len(missing)} of its keys are missing ({', '.join(missing[:3])})"
                   if missing else f"shapes differ ({'; '.join(mismatched[:3])})")
        raise ValueError(f"{source} holds no graph branch of this model's configuration: "
                         f"{problem}")
    branch.load_state_dict({k: picked[k] for k in own})


def _sub_state(state: Dict[str, Tensor], prefix: str) -> Dict[str, Tensor]:
    return {k[len(prefix):]: v for k, v in state.items()
            if isinstance(k, str) and k.startswith(prefix)}


def start_from_graph_model(model: torch.nn.Module, state: Dict[str, Tensor],
                           source: str = "state dict") -> None:
    r"""Starts ``model`` from a trained graph model's ``state_dict()`` (``state``):
    its graph branch, and its pose head where it fits.

    * ORGPoseNet (or ORGMapNet's per-frame network) from an ORGOnly: the graph
      branch and the pose head are copied, the head's first layer getting zero
      weights on :math:`\mathbf{x}_c`. The model then predicts exactly what the
      ORGOnly does, and training adds what the image contributes.
    * from a model with a head of the same shape: both are copied.
    * otherwise only the graph branch is.

    Raises:
        ValueError: naming ``source`` when ``state`` holds no graph branch of
            this configuration.
    """
    inner = frame_network(model)
    load_graph_branch_state(graph_branch_of(inner), state, source)
    if not any(isinstance(k, str) and k.startswith("model.") for k in state):
        head = _sub_state(state, "head.")
    else:
        head = _sub_state(state, "model.head.")
    own_head = getattr(inner, "head", None)
    if not head or not isinstance(own_head, PoseHead):
        return
    own = own_head.state_dict()
    if all(k in head and head[k].shape == v.shape for k, v in own.items()):
        own_head.load_state_dict({k: head[k] for k in own})
        return
    w, own_w = head.get("fc.lin.weight"), own["fc.lin.weight"]
    width = getattr(inner, "graph_channels", None)
    fits = (w is not None and width is not None and w.shape == (own_w.size(0), width)
            and all(k in head and head[k].shape == v.shape
                    for k, v in own.items() if k != "fc.lin.weight"))
    if not fits:
        return
    grown = torch.zeros_like(own_w)
    grown[:, :width] = w  # the head sees [x_g, x_c]
    own_head.load_state_dict({k: grown if k == "fc.lin.weight" else head[k] for k in own})


def trunk_of(model: torch.nn.Module) -> ResNetTrunk:
    """The ResNet trunk of an image model (PoseNet, ORGPoseNet, or the per-frame
    network of MapNet / ORGMapNet); :class:`ValueError` for a model without one."""
    trunks = [m for m in frame_network(model).modules() if isinstance(m, ResNetTrunk)]
    if len(trunks) != 1:
        raise ValueError(f"{type(model).__name__} has {len(trunks)} ResNet trunks, not one")
    return trunks[0]


def freeze_trunk(model: torch.nn.Module, upto: str = "layer4") -> ResNetTrunk:
    r"""Freezes the ResNet trunk of an image model (:func:`trunk_of`) from its
    stem up to and including stage ``upto`` (:data:`TRUNK_STAGES`; ``layer4``, the
    default: the whole trunk). The frozen parameters stop requiring gradients, so
    the optimiser leaves them out and the backward pass stops at the first stage
    that trains, and the frozen stages stay in eval mode, BatchNorm on its running
    statistics, whatever ``model.train()`` says. With the trunk of a trained
    PoseNet (:func:`start_from_image_model`) and ``upto="layer4"`` the rest of an
    ORGPoseNet trains on exactly the image features PoseNet's head saw; with
    ``upto="layer3"`` only ``layer4`` adapts, at a fraction of the whole trunk's
    backward cost. Returns the trunk; :class:`ValueError` for a model without one
    or an unknown stage."""
    return trunk_of(model).freeze(upto)


def start_from_image_model(model: torch.nn.Module, state: Dict[str, Tensor],
                           source: str = "state dict") -> None:
    r"""Starts the ResNet trunk of ``model`` from the trunk in a trained model's
    ``state_dict()`` (``state``): e.g. an ORGPoseNet from a trained PoseNet, whose
    trunk has learned the scene's appearance. Everything else of ``model`` keeps
    its initialisation (or what :func:`start_from_graph_model` gave it).

    Raises:
        ValueError: naming ``source`` when ``state`` holds no trunk of this
            backbone (another ResNet depth, or no image model at all).
    """
    own = trunk_of(model).state_dict()
    first = next(iter(own))
    prefixes = sorted((k[:-len(first)] for k in state if isinstance(k, str)
                       and k.endswith(first) and k[:-len(first)][-1:] in ("", ".")), key=len)
    for prefix in prefixes:
        picked = {k: state.get(prefix + k) for k in own}
        if all(v is not None and v.shape == own[k].shape for k, v in picked.items()):
            trunk_of(model).load_state_dict(picked)
            return
    what = (f"its trunk at '{prefixes[0]}' is not a {trunk_of(model).name}" if prefixes
            else "it has no ResNet trunk")
    raise ValueError(f"{source} holds no image trunk this model can start from: {what}")


OrgLike = Union[ORGConfig, Dict[str, object], None]


def _build_graph_branch(graph_branch: Optional[torch.nn.Module], graph_channels: Optional[int],
                        org: OrgLike, norm: NormSpec, act: ActSpec) -> tuple:
    """The graph branch of ORGPoseNet / ORGOnly and its width: ``graph_branch`` as
    given, else an :class:`~org_pyg.nn.ObjectRelationGraph` built from ``org`` with
    the network's norm and activation."""
    if graph_branch is not None:
        if org is not None and not ORGConfig.coerce(org).is_default():
            raise ValueError("org configures the built-in ORG branch, which graph_branch "
                             "replaces; give one of them")
        width = getattr(graph_branch, "out_channels", None) or graph_channels
        if width is None:
            raise ValueError("graph_channels is required when graph_branch has no "
                             "'out_channels' attribute")
        return graph_branch, int(width)
    if graph_channels is not None:
        raise ValueError("graph_channels is the width of a custom graph_branch; the ORG "
                         "branch's width is org.out_channels")
    branch = ObjectRelationGraph.from_config(org, norm=norm, act=act)
    return branch, branch.out_channels


class PoseNet(PoseRegressor):
    r"""PoseNet as used by MapNet: a ResNet trunk, global average pooling,
    ``Linear(C, feat_channels)`` → ReLU → dropout, and two ``Linear(feat_channels, 3)``
    heads for translation and log quaternion.

    Args:
        backbone (str): ``"resnet18"``, ``"resnet34"`` or ``"resnet50"``.
            (default: ``"resnet34"``)
        backbone_weights (str, optional): local torchvision state dict; ``None``
            for random initialisation.
        feat_channels (int): width of the feature layer. (default: ``2048``)
        dropout (float): dropout rate. (default: ``0.5``)

    Shapes:
        - **input:** ``images`` :math:`(B, 3, H, W)`; ``graphs`` ignored
        - **output:** :math:`(B, 6)` as ``[t, r]``
    """

    def __init__(self, backbone: str = "resnet34", backbone_weights=None,
                 feat_channels: int = 2048, dropout: float = 0.5):
        super().__init__()
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {dropout}")
        self.backbone = ResNetTrunk(backbone, backbone_weights)
        self.fc = torch.nn.Linear(self.backbone.out_channels, feat_channels)
        self.dropout = torch.nn.Dropout(dropout)
        self.fc_t = torch.nn.Linear(feat_channels, 3)
        self.fc_r = torch.nn.Linear(feat_channels, 3)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Re-initialises the layers on top of the backbone (the backbone keeps its weights)."""
        for m in (self.fc, self.fc_t, self.fc_r):
            _init_new(m)

    def backbone_parameters(self) -> Iterator[torch.nn.Parameter]:
        return self.backbone.parameters()

    def forward(self, images: Tensor, graphs: Optional[GraphsLike] = None) -> Tensor:
        x = self.backbone(images).mean(dim=(2, 3))
        x = self.dropout(torch.relu(self.fc(x)))
        return torch.cat([self.fc_t(x), self.fc_r(x)], dim=-1)


class ORGPoseNet(PoseRegressor):
    r"""PoseNet with an Object Relation Graph branch (Qiao et al.):

    .. math::
        \mathbf{x}_c = \mathrm{ImageBranch}(I), \quad
        \mathbf{x}_g = \mathrm{ORG}(\mathcal{G}), \quad
        [\mathbf{t}, \mathbf{r}] = \mathrm{Head}([\mathbf{x}_g \,\|\, \mathbf{x}_c]).

    The defaults are the paper's configuration: ResNet-34, a 3×3 conv 512 → 512,
    :math:`\mathbf{x}_c, \mathbf{x}_g \in \mathbb{R}^{1024}`, four ORG layers of
    widths 64, 64, 128, 256 with :math:`k = 5`, max aggregation and dynamic graphs,
    and a head 2048 → 512 → 2 × 3. Every width and the ORG settings are arguments,
    so the paper's ablations are configurations. Note that ``org.layers=0`` keeps the
    graph branch (per-object encoding, fusion and pooling, no relation layers); the
    paper's "0 layers" row is the plain image network (:class:`PoseNet`).

    Args:
        backbone (str): ResNet name. (default: ``"resnet34"``)
        backbone_weights (str, optional): local torchvision state dict.
        conv_channels (int): width of the 3×3 conv on the trunk. (default: ``512``)
        image_channels (int): width of :math:`\mathbf{x}_c`. (default: ``1024``)
        graph_branch (Module, optional): replaces the ORG branch; any module mapping
            a :class:`~torch_geometric.data.Batch` of :math:`B` graphs to
            :math:`(B, F_g)` (all-zero rows for graphs without nodes are the
            convention), with an ``out_channels`` attribute or ``graph_channels``.
            (A custom ``encoder`` or ``conv`` goes in this way:
            ``graph_branch=ObjectRelationGraph.from_config(cfg, conv=...)``.)
        graph_channels (int, optional): width :math:`F_g` of a ``graph_branch``
            without an ``out_channels`` attribute.
        org (ORGConfig or dict, optional): the ORG branch's settings, an
            :class:`~org_pyg.nn.ORGConfig` or a mapping of its fields (``layers``,
            ``channels``, ``in_channels``, ``fuse_channels``, ``out_channels`` (the
            width of :math:`\mathbf{x}_g`), ``k``, ``aggr``, ``dynamic``,
            ``class_encoding``, ...); validated when the model is built.
            (default: the paper's, ``ORGConfig()``)
        hidden_channels (int): head hidden width. (default: ``512``)
        dropout (float): head dropout. (default: ``0.5``)
        norm, act: norm and activation of the new blocks. (default: batch norm, LeakyReLU(0.2))
        image_dropout (float): in training, the probability that a frame's image
            feature :math:`\mathbf{x}_c` is zeroed before the head, so the head
            also learns to locate a frame from its objects alone. (default: ``0``,
            the paper)
        graph_dropout (float): in training, the probability that a frame's graph
            feature :math:`\mathbf{x}_g` is zeroed instead (never both features of
            one frame), so the head also learns to locate a frame from its image
            alone. ``image_dropout + graph_dropout`` must stay below 1.
            (default: ``0``, the paper)

    Shapes:
        - **input:** ``images`` :math:`(B, 3, H, W)`; ``graphs`` a ``Batch`` (or a
          list) of :math:`B` graphs with ``x`` :math:`(N, 5)`; any may be empty
        - **output:** :math:`(B, 6)` as ``[t, r]``
    """

    takes_graphs = True
    image_counterpart = "posenet"

    def __init__(self, backbone: str = "resnet34", backbone_weights=None,
                 conv_channels: int = 512, image_channels: int = 1024,
                 graph_branch: Optional[torch.nn.Module] = None,
                 graph_channels: Optional[int] = None, org: OrgLike = None,
                 hidden_channels: int = 512, dropout: float = 0.5,
                 norm: NormSpec = "batch_norm", act: ActSpec = "leaky_relu",
                 image_dropout: float = 0.0, graph_dropout: float = 0.0):
        super().__init__()
        for name, p in (("image_dropout", image_dropout), ("graph_dropout", graph_dropout)):
            if not 0.0 <= p < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {p}")
        if image_dropout + graph_dropout >= 1.0:
            raise ValueError(f"image_dropout + graph_dropout must be below 1 (a frame keeps "
                             f"one of its features), got {image_dropout} + {graph_dropout}")
        self.image_dropout = float(image_dropout)
        self.graph_dropout = float(graph_dropout)
        self.image_branch = ImageBranch(backbone, backbone_weights, conv_channels,
                                        image_channels, norm=norm, act=act)
        self.graph_branch, self.graph_channels = _build_graph_branch(
            graph_branch, graph_channels, org, norm, act)
        self.head = PoseHead(self.graph_channels + image_channels, hidden_channels,
                             dropout, norm=norm, act=act)

    def backbone_parameters(self) -> Iterator[torch.nn.Parameter]:
        return self.image_branch.trunk.parameters()

    def forward(self, images: Tensor, graphs: GraphsLike) -> Tensor:
        x_c = self.image_branch(images)
        lost = None
        if self.training and (self.image_dropout > 0 or self.graph_dropout > 0):
            # one draw per frame: below image_dropout the image feature is zeroed,
            # in the next graph_dropout the graph feature
            u = torch.rand(x_c.size(0), 1, device=x_c.device)
            if self.image_dropout > 0:
                x_c = x_c * (u >= self.image_dropout).to(x_c.dtype)
            if self.graph_dropout > 0:
                lost = (u >= self.image_dropout) & (u < self.image_dropout + self.graph_dropout)
        x_g = self.graph_branch(_as_batch(graphs, images.size(0), images.device))
        if lost is not None:
            x_g = x_g * (~lost).to(x_g.dtype)
        return self.head(torch.cat([x_g, x_c], dim=-1))


class ORGOnly(PoseRegressor):
    r"""Pose from the detected objects alone: the ORG feature :math:`\mathbf{x}_g`
    through the ORGPoseNet head, no image branch. It measures how much the object
    relations carry by themselves; an image without detections gets the pose the
    head predicts from an all-zero feature.

    Args:
        graph_branch, graph_channels, org, hidden_channels, dropout, norm, act: as in
            :class:`ORGPoseNet`.

    Shapes:
        - **input:** ``graphs`` a ``Batch`` (or list) of :math:`B` graphs; or
          ``(images, graphs)``, the images being ignored, so it can stand in for
          :class:`ORGPoseNet`
        - **output:** :math:`(B, 6)` as ``[t, r]``
    """

    takes_images = False
    takes_graphs = True

    def __init__(self, graph_branch: Optional[torch.nn.Module] = None,
                 graph_channels: Optional[int] = None, org: OrgLike = None,
                 hidden_channels: int = 512, dropout: float = 0.5,
                 norm: NormSpec = "batch_norm", act: ActSpec = "leaky_relu"):
        super().__init__()
        self.graph_branch, self.graph_channels = _build_graph_branch(
            graph_branch, graph_channels, org, norm, act)
        self.head = PoseHead(self.graph_channels, hidden_channels, dropout, norm=norm, act=act)

    def forward(self, images_or_graphs, graphs: Optional[GraphsLike] = None) -> Tensor:
        if graphs is None:
            graphs = images_or_graphs
            if isinstance(graphs, (list, tuple)):
                graphs = Batch.from_data_list(list(graphs))
            num = graphs.num_graphs if isinstance(graphs, Batch) else 1
            device = next(self.head.parameters()).device
        else:
            num, device = images_or_graphs.size(0), images_or_graphs.device
        return self.head(self.graph_branch(_as_batch(graphs, num, device)))


class MapNet(PoseRegressor):
    r"""MapNet: a single-frame pose network applied to every frame of a tuple. The
    multi-frame constraint lives in the loss (:class:`~org_pyg.pose.MapNetCriterion`);
    at test time a MapNet is used on single frames like its inner model.

    Args:
        model (Module, optional): the per-frame network, called as
            ``model(images, graphs)``. (default: a :class:`PoseNet` built from
            ``**kwargs``)
        **kwargs: :class:`PoseNet` arguments when ``model`` is not given.

    Shapes:
        - **input:** ``images`` :math:`(B, S, 3, H, W)`; optional ``graphs``, a
          ``Batch`` (or list) of :math:`B \cdot S` graphs in row-major
          :math:`(b, s)` order
        - **output:** :math:`(B, S, 6)`
    """

    takes_tuples = True

    def __init__(self, model: Optional[torch.nn.Module] = None, **kwargs):
        super().__init__()
        if model is not None and kwargs:
            raise ValueError(f"pass either model or its arguments, got both "
                             f"(arguments: {sorted(kwargs)})")
        self.model = model if model is not None else self.default_model(**kwargs)

    @staticmethod
    def default_model(**kwargs) -> torch.nn.Module:
        return PoseNet(**kwargs)

    @property
    def frame_network(self) -> torch.nn.Module:
        return self.model

    def backbone_parameters(self) -> Iterator[torch.nn.Parameter]:
        fn = getattr(self.model, "backbone_parameters", None)
        return fn() if callable(fn) else iter(())

    def forward(self, images: Tensor, graphs: Optional[GraphsLike] = None) -> Tensor:
        if images.dim() != 5:
            raise ValueError(f"images must have shape [B, S, 3, H, W], got {tuple(images.shape)}")
        B, S = images.shape[:2]
        flat = images.reshape(B * S, *images.shape[2:])
        return self.model(flat, graphs).view(B, S, -1)


class ORGMapNet(MapNet):
    r"""MapNet over :class:`ORGPoseNet`: ``images`` :math:`(B, S, 3, H, W)` and a
    ``Batch`` of :math:`B \cdot S` graphs in row-major :math:`(b, s)` order →
    :math:`(B, S, 6)`.

    Args:
        model (Module, optional): the per-frame network. (default: an
            :class:`ORGPoseNet` built from ``**kwargs``)
        **kwargs: :class:`ORGPoseNet` arguments.
    """

    takes_graphs = True
    image_counterpart = "mapnet"

    @staticmethod
    def default_model(**kwargs) -> torch.nn.Module:
        return ORGPoseNet(**kwargs)

    def forward(self, images: Tensor, graphs: GraphsLike) -> Tensor:  # type: ignore[override]
        if graphs is None:
            raise ValueError("ORGMapNet needs the detection graphs of every frame")
        return super().forward(images, graphs)


#: Name → model class.
MODELS: Dict[str, Callable[..., torch.nn.Module]] = {
    "posenet": PoseNet,
    "mapnet": MapNet,
    "orgposenet": ORGPoseNet,
    "orgmapnet": ORGMapNet,
    "orgonly": ORGOnly,
}
_BUILTIN = frozenset(MODELS)


def register_model(name: str, **kind) -> Callable:
    """Decorator adding a model class or factory to :data:`MODELS` under ``name``.

    The model is called as ``model(images, graphs)``. What it takes comes from its
    class attributes (:class:`PoseRegressor`), or for a factory function from
    ``kind`` (``takes_images``, ``takes_graphs``, ``takes_tuples``,
    ``image_counterpart``), which are set on it as attributes.

    Example:
        >>> @register_model("boxes_mean", takes_images=False, takes_graphs=True)
        ... def boxes_mean(**cfg): ...
    """
    unknown = sorted(set(kind) - set(ModelKind.__dataclass_fields__))
    if unknown:
        raise ValueError(f"register_model: unknown model attributes {unknown}; expected "
                         f"some of {sorted(ModelKind.__dataclass_fields__)}")

    def wrap(factory):
        key = name.lower()
        if key in MODELS:
            raise ValueError(f"a model named {name!r} is already registered")
        for attr, value in kind.items():
            setattr(factory, attr, value)
        MODELS[key] = factory
        _catalogue.add(key, model_kind(factory))
        return factory

    return wrap


def unregister_model(name: str) -> None:
    """Removes a model added with :func:`register_model` (built-in models stay)."""
    key = name.lower()
    if key in _BUILTIN:
        raise ValueError(f"{name!r} is a built-in model")
    MODELS.pop(key, None)
    _catalogue.remove(key)


def build_model(name: str, **cfg) -> torch.nn.Module:
    r"""Builds a registered model from its name and keyword configuration.

    Args:
        name (str): ``"posenet"``, ``"mapnet"``, ``"orgposenet"``, ``"orgmapnet"``,
            ``"orgonly"`` or a name added with :func:`register_model` (case-insensitive).
        **cfg: the model's constructor arguments; for ``"mapnet"`` / ``"orgmapnet"``
            those of the inner per-frame network.

    Example:
        >>> model = build_model("orgposenet", backbone="resnet18", org={"layers": 2, "k": 3})
    """
    key = str(name).lower()
    if key not in MODELS:
        raise ValueError(f"unknown model {name!r}; choose one of {sorted(MODELS)}")
    try:
        return MODELS[key](**cfg)
    except TypeError as exc:
        if "unexpected keyword argument" not in str(exc):
            raise
        moved = [a for a in MOVED_ORG_ARGUMENTS if f"argument '{a}'" in str(exc)]
        hint = (f" (the ORG settings moved to org=ORGConfig(...): {moved[0]} is "
                f"org.{MOVED_ORG_ARGUMENTS[moved[0]]})" if moved else
                " (org_kwargs entries moved to org=ORGConfig(...))"
                if "argument 'org_kwargs'" in str(exc) else "")
        raise ValueError(f"bad configuration for model {name!r}: {exc}{hint}") from exc


def list_models() -> List[str]:
    """Names accepted by :func:`build_model`."""
    return sorted(MODELS)
