# ORGPoseNet: PoseNet with the object relation graph branch (4 layers 64-64-128-256, k = 5)
# on the rendered synthetic scene, 'small' preset (test splits: in_distribution, and shifted under another appearance).
# The paper's hyper-parameters (Adam, weight decay 5e-4, backbone lr 1e-4, head lr 1e-3 / 10
# at epoch 300 of 600, batch 64, short side 256 px). Every other field keeps its default;
# `org-pyg train --config THIS --print-config` shows them all.
# The paper starts from ImageNet weights: --set model.kwargs.backbone_weights=PATH
# (a local torchvision resnet34 state dict).
# Train: org-pyg train --config synthetic/orgposenet
# Eval:  org-pyg eval --config synthetic/orgposenet --checkpoint runs/synthetic/orgposenet
model:  # the network
  name: orgposenet  # posenet | mapnet | orgposenet | orgmapnet | orgonly
  kwargs:  # constructor arguments of the model (mapnet / orgmapnet: those of the per-frame network), e.g. backbone: resnet34, backbone_weights: path/to/resnet34.pth, dropout: 0.5; the ORG settings go in model.org
    backbone: resnet34
    backbone_weights: null
  org:  # graph models (orgposenet, orgmapnet, orgonly): the object relation graph (ORGConfig); the image-only models take none
    layers: 4  # number of relation layers: truncates channels or repeats its last width; null = one per width; 0 = no relation layers (encoder, fusion, pooling only)
    k: 5  # neighbours per node (paper: 5)
    # class_encoding: embedding  # scalar (the class id as one number, the paper) | embedding | onehot; the last two need num_classes
    # num_classes: auto  # classes for embedding / onehot: a number, or auto (counted from the dataset); null for scalar
dataset:  # the frames
  name: synthetic  # 7scenes | rio10 | robotcar | synthetic
  root: ''  # dataset root folder (synthetic: the folder the scene is rendered into; '' = the cache)
  scene: small  # scene / route (7-Scenes: chess ...; RIO10: seq01 ...; RobotCar: full; synthetic: the preset tiny | small | full)
  train_split: train  # split trained on
  val_split: in_distribution  # split validated on during training (synthetic: held-out walks, training appearance)
  test_split: shifted  # split `org-pyg eval` uses unless --split is given (synthetic: in_distribution | shifted)
  image_size: 256  # short side of the network input in pixels (paper: 256)
  detections: optional  # optional (empty graph when a file is missing) | required | none (image-only) | instances (RIO10 masks)
  box_units: normalized  # units of the boxes fed to the graph models: normalized (cx, cy, w, h divided by the image width / height) | pixels (cx, cy, w, h times the detection image's width / height, clipped to it as the detections are; the authors' code instead feeds [cy, cx, h, w] in pixels of a frame stretched to 341 px wide (RIO10: 455 px tall), unclipped); applied to every split
  drop_classes: [person, car]  # detection classes removed before the graph is built (e.g. dynamic objects: [person, car])
  pose_stats: auto  # auto (pose_stats.txt beside the scene, else the dataset's default) | computed (mean / std of the training split) | none (mean 0, std 1) | a path
  pixel_stats: auto  # auto (stats.txt beside the scene, else ImageNet's) | imagenet | none | a path
  kwargs:  # further dataset arguments (RobotCar: traversal, images; RIO10: intrinsics; synthetic: seed and SyntheticConfig fields); a value may be given per split, e.g. traversal: {train: [...], test: FULL1}
    seed: 0
optim:  # optimiser and schedule
  lr: 0.001  # learning rate of everything but the backbone (paper: 1e-3)
  backbone_lr: 0.0001  # learning rate of the image backbone (paper: 1e-4)
  weight_decay: 0.0005  # Adam weight decay of the model (paper: 5e-4); the loss weights beta, gamma get none
  milestones: [300]  # epochs at which the decayed groups' lr is multiplied by lr_gamma (paper: 300 of 600)
  lr_gamma: 0.1  # factor applied at each milestone (paper: 0.1)
  decay_groups: [head, loss]  # parameter groups the schedule applies to (backbone | head | loss); the paper keeps the backbone's lr constant
loss:  # the criterion
  beta: 0.0  # initial translation weight beta (paper: 0)
  gamma: -3.0  # initial rotation weight gamma (paper: -3)
eval:  # evaluation; DCRE on the rendered depth with the camera of synthetic.json
  dcre: true  # report RIO10's DCRE family (DCRE(0.05), DCRE(0.15), Outlier(0.5), Score) when the split has depth images; `org-pyg eval --no-dcre` turns it off
  dcre_stride: 1  # DCRE on every n-th depth pixel in each direction (1 = every pixel, the metric as defined); >1 is faster and approximate
epochs: 600  # training epochs (paper: 600)
batch_size: 64  # frames (or tuples) per optimiser step, summed over all processes (paper: 64 for ORGPoseNet, 20 tuples for ORGMapNet)
seed: 0  # seed of initialisation, shuffling and augmentation
output: runs/synthetic/orgposenet  # run folder: checkpoints/, metrics.jsonl, config.yaml
val_every: 10  # validate every n epochs (and after the last); 0 = never
num_workers: 0  # DataLoader worker processes per training process
