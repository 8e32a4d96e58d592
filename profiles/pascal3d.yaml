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
infer:
  n_dropout: 50              # N_D Monte-Carlo dropout runs
search:
  sigma: 0.01                # pseudo-target noise std, normalised image coordinates
# Three recursions r1-r3: the default `recursions` of params.yaml.
