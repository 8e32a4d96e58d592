# Semi-supervised benchmark profile (pph benchmark run; reports/benchmark.md).
# Pinned here so the benchmark's setting does not drift with params.yaml's defaults.
# Every experiment adds data.labeled_fraction and its own keys (pph/tools/benchmark.py).
data:
  n_train_per_category: 200
  n_test_per_category: 60
train:
  # 80 epochs of 20 steps: doubling 1600 steps changes the 100 % model's validation 2D L2 by
  # +0.6 % (reports/benchmark/curves/f100.json); recursion 0 below 100 % labels trains for the
  # budget of its lowest validation error (reports/benchmark/plan.yaml r0_epochs)
  epochs: 80
  recursion_epochs: 80
  steps_per_epoch: 20
  batch_size: 32
  lr: 0.001
  lr_schedule: cosine       # anneal each run over its own epochs (reports/benchmark/curves)
  recursion_lr: 0.0001
  fresh_start_each_recursion: true
infer:
  n_dropout: 50
search:
  n_candidates: 32
  sigma: 0.015
  n_rounds: 20
