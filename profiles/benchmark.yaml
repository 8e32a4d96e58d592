# Semi-supervised benchmark profile (pph benchmark run; reports/benchmark.md).
# Pinned here so the benchmark's setting does not drift with params.yaml's defaults.
# Every experiment adds data.labeled_fraction and its own keys (pph/tools/benchmark.py).
data:
  n_train_per_category: 200
  n_test_per_category: 60
train:
  epochs: 20
  recursion_epochs: 20
  steps_per_epoch: 20
  batch_size: 32
  lr: 0.001
  recursion_lr: 0.0001
  fresh_start_each_recursion: true
infer:
  n_dropout: 50
search:
  n_candidates: 32
  sigma: 0.015
  n_rounds: 20
