# The default profile: the main job, end to end on 2 CPU cores in minutes.
# Every section maps onto a typed dataclass in pph/config.py; unknown keys are errors and every
# key is required (the code holds no defaults: this file is their only source).
# Other profiles (profiles/*.yaml) are overlays of the keys that differ:
#   make repro PROFILE=tiny   ->   dvc exp run -S <each overlay key>=<value>

data:
  source: synthetic          # synthetic | pascal3d
  hulls: pipeline/hulls/builtin/synthetic.yaml  # hull file: a dependency of prepare (dvc.yaml),
                             # so a path; `pph` commands also take a built-in name (synthetic)
  categories: []             # empty: every category of the hull set
  image_size: 64
  n_train_per_category: 200
  n_test_per_category: 60
  labeled_fraction: 0.1      # in (0, 1]; chosen per category, nested across fractions
  extra_labeled: data/README.md  # none (the stand-in DVC can track); or a CSV whose
                             # sample_id column names training samples labeled too
                             # (pph suggest's suggested.csv: README "Which images to label next")
  seed: 0
  synth:                     # procedural generator (pipeline.synth.SynthConfig)
    elevation_range: [0.0, 40.0]   # camera elevation, degrees
    max_tilt: 10.0                 # in-plane rotation, degrees
    fill_range: [0.55, 0.85]       # object box side / image side
    translation_jitter: 0.08
    truncation_prob: 0.1
    truncation_range: [0.15, 0.4]
    shape_scale: 1.0               # std of the non-rigid shape coefficients
    colour_jitter: 0.1
    light_jitter: 0.35
    noise_std_range: [1.0, 5.0]    # Gaussian pixel noise, 0..255 levels
    blur_sigma_range: [0.35, 0.8]  # pixels
    visibility_tol: 1.0            # depth tolerance of the keypoint visibility test, pixels
  pascal3d:                  # source pascal3d: C3DPO's files (docs/pascal3d.md)
    # dvc.yaml makes these paths dependencies of prepare, and DVC stops on a dependency that
    # does not exist; the synthetic source reads none of them, so here they name data/README.md
    # (profiles/pascal3d.yaml sets the default layout, data/pascal3d/...)
    train_json: data/README.md
    val_json: data/README.md
    image_root: data/README.md
    bbox_enlarge: 1.1
    missing_images: stop     # stop | skip

model:
  backbone: compact          # compact | resnet18 | resnet50 (torchvision extra)
  backbone_weights: null     # local file with ImageNet weights (never downloaded)
  freeze_backbone: false
  d_model: 96
  n_heads: 4
  n_encoder_layers: 1
  n_decoder_layers: 2
  dim_feedforward: 192
  transformer_dropout: 0.0
  seg_channels: 48
  seg_dropout: 0.2           # p_D, after every decoder layer (MC dropout)
  coordconv: true
  lifter_width: 256
  lifter_layers: 3
  shape_basis: 10
  context_dim: 32
  lifter_input_scale: 1.0
  n_canonical_rotations: 4
  inplane_augment_angle: 0.3927   # pi / 8
  detach_lifter_input: false

train:
  epochs: 20                 # recursion 0
  recursion_epochs: 20       # each recursion r > 0 (from scratch, as recursion 0; see below)
  steps_per_epoch: 20        # 0: one pass over the samples used
  batch_size: 32
  unlabeled_fraction: 0.5
  lr: 0.001                  # recursion 0
  recursion_lr: 0.0001       # only when recursions fine-tune (fresh_start_each_recursion: false)
  weight_decay: 0.0001
  lr_decay_epochs: []
  lr_schedule: constant      # constant (x 0.1 at each lr_decay_epochs) | cosine (per epoch,
                             # from lr towards 0 over the run's epochs; profiles/benchmark.yaml)
  w_2d: 1.0
  w_seg: 1.0
  w_reproj: 1.0
  w_canon: 1.0
  w_unlabeled: 1.0
  balance_unlabeled_seg: true   # pseudo-labeled pixels of background and of planes weigh half
                                # each in the segmentation loss; false: one mean over all, which
                                # teaches the segmentation to shrink the object (certain labels
                                # are mostly background: reports/benchmark_notes.md)
  seed: 0
  num_threads: 2
  device: cpu                # auto | cpu | cuda (torchrun: rank r uses cuda:LOCAL_RANK)
  amp: false                 # mixed precision, CUDA only
  sync_batchnorm: false      # torchrun on CUDA: SyncBatchNorm over the global batch
  full_labels_no_segmentation: true
  fresh_start_each_recursion: true   # retrain from scratch on labeled + pseudo-labeled samples
                                     # (reports/benchmark_notes.md: fine-tuning kept r0's errors)

infer:
  n_dropout: 50              # N_D
  alpha: 0.05                # Welch t-test level: p >= alpha is uncertain
  alpha_decay: 1.0           # recursion K's level is alpha * alpha_decay^(K-1): below 1 it
                             # tightens as the model grows confident (1: the paper's fixed level)
  batch_size: 8              # images per batch; each carries N_D segmentation passes
  seed: 0                    # dropout masks

filter:
  use_mc: true
  use_visibility: true
  use_agreement: true
  occlusion_threshold: 0.5
  oracle_labels: none        # none | search | all. A diagnostic, not the method: the
                             # ground-truth segmentation of the unlabeled samples (every pixel
                             # certain) replaces the labels the search scores against (search)
                             # or those and the segmentation branch's (all): the ceiling of any
                             # filter (reports/benchmark_notes.md)

search:
  enabled: true              # false: plain self-training (target = own prediction)
  n_candidates: 32           # n_Q
  sigma: 0.015               # Gaussian noise std, normalised image coordinates (0.96 px)
  n_rounds: 20               # 1: the paper's single step; more iterate from the last targets
  seed: 0
  online: false              # true: train@rK also searches in its steps, around the model's
                             # current predictions (the paper's online search)
  online_every: 1            # with online: every k-th step searches, the rest use the targets
  online_start_epoch: 0      # with online: the first epoch (0-based) that searches; a fresh
                             # start predicts noise at first (pipeline/train/online.py)

evaluate:
  batch_size: 64

report:
  gallery_samples: 16

# Launcher of the stages that can run on several processes (train, infer, filter, search),
# for dvc.yaml's `cmd: ${launcher} -m pph ...`: `python` (one process) or e.g.
# `torchrun --nproc_per_node 8` (README, "Scaling out"; docs/scaling.md).
launcher: python

recursions:
  r1: {prev: r0}
  r2: {prev: r1}
  r3: {prev: r2}
