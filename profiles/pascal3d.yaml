# PASCAL3D+ with the paper's settings (C3DPO's pre-processed keypoints plus the PASCAL3D+
# images; see docs/pascal3d.md for the data layout). The semi-supervised runs freeze the
# backbone; the 100 %-label model fine-tunes it and has no segmentation branch:
#   dvc exp run -S model.freeze_backbone=false -S data.labeled_fraction=1.0  (plus this profile)
data:
  source: pascal3d
  hulls: pipeline/hulls/builtin/pascal3d.yaml  # pascal3d-fine.yaml: the supplement's ablation
  image_size: 224            # ImageNet ResNet input size; segmentation at 1/4 = 56 x 56
  pascal3d:                  # dependencies of prepare (dvc.yaml); git-ignored, see docs/pascal3d.md
    train_json: data/pascal3d/pascal3d_train.json
    val_json: data/pascal3d/pascal3d_val.json
    image_root: data/pascal3d/images
model:
  backbone: resnet50
  backbone_weights: models/imagenet/resnet50.pth   # torchvision ImageNet state_dict, local
  freeze_backbone: true
  seg_dropout: 0.2           # p_D
  lifter_width: 1024         # C3DPO's PASCAL3D+ lifter: width 1024, 6 layers, basis 10
  lifter_layers: 6
  shape_basis: 10
train:
  device: auto
  # The budget, in full passes over the samples each run uses (docs/pascal3d.md, "Budget"):
  # C3DPO's published PASCAL3D+ schedule is 60 epochs over these 19,134 entries, and the
  # benchmark's own learning curve converged at 64 passes (the 100 % model, 1,600 steps of 32
  # over 800 samples: doubling it moved the validation 2D L2 by +0.7 %,
  # reports/benchmark/curves/f100.json). Cosine annealing over each run, as the benchmark
  # chose. Confirm on the real data with `pph benchmark curve ... --profile pascal3d`.
  epochs: 60                 # recursion 0: 60 passes over the labeled samples
  recursion_epochs: 60       # each recursion: 60 passes over labeled + unlabeled
  steps_per_epoch: 0         # 0: an epoch is one full pass
  lr_schedule: cosine
infer:
  n_dropout: 50              # N_D Monte-Carlo dropout runs
search:
  sigma: 0.01                # pseudo-target noise std, normalised image coordinates
# Three recursions r1-r3: the default `recursions` of params.yaml.
