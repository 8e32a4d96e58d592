# CI profile: the whole DAG end to end in at most 3 minutes on 2 cores.
data:
  n_train_per_category: 24
  n_test_per_category: 8
  labeled_fraction: 0.25
train:
  epochs: 2
  batch_size: 16
  steps_per_epoch: 0
  recursion_epochs: 2
infer:
  n_dropout: 8
search:
  n_candidates: 8
report:
  gallery_samples: 4
