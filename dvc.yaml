# The PPH pipeline. Recursion 0 bootstraps on labeled samples; each recursion rK of
# params.yaml's `recursions` (rK: {prev: r(K-1)}) turns the previous model's predictions on
# the unlabeled samples into pseudo-labels and retrains:
#   infer@rK -> filter@rK -> search@rK -> train@rK -> evaluate@rK
# The stages that can run distributed (train_r0, train, infer, filter, search) start with
# `${launcher}`: `python` in params.yaml; on a cluster e.g.
# `torchrun --standalone --nproc_per_node 8` (README "Scaling out", docs/scaling.md).
#
# Every stage lists (tests/test_dvc_deps.py checks the deps: each one needed, none missing)
# - its code: every file of `pipeline/` and `stages/` that `python -m pph <command>`
#   imports, at any depth and including imports inside functions (pph/cli.py, the
#   command's module, their imports ...); a whole package where the stage imports all or
#   nearly all of it (pipeline/hulls also holds the built-in hull files);
# - its data: every path its cmd passes (outputs under outs/metrics/plots), and for prepare
#   the files that its params point at (`${data.hulls}`, `${data.pascal3d.*}`; DVC needs each
#   to exist, so while the source is synthetic params.yaml points the PASCAL3D+ ones at
#   data/README.md; docs/pascal3d.md, "DVC dependencies");
# - exactly the params it reads.
# Every path option of a stage command is required, so the cmd names each one.
# DVC metrics are the headline figures only, so `dvc metrics show` fits a terminal:
# reports/<model>/metrics.json, each split's five means. The per-category detail beside it
# (per_category.json), the pseudo-label statistics (filter.json, search.json) and the
# summary are plain outputs, committed like the metrics (cache: false).
stages:
  prepare:
    cmd: python -m pph prepare --out data/prepared
    deps:
      - stages/__init__.py
      - stages/prepare.py
      - pph/__init__.py
      - pph/__main__.py
      - pph/cli.py
      - pph/config.py
      - pph/data.py
      - pph/options.py
      - pipeline/__init__.py
      - pipeline/args
      - pipeline/data
      - pipeline/errors.py
      - pipeline/hulls
      - pipeline/ops/__init__.py
      - pipeline/ops/crop.py
      - pipeline/ops/image_io.py
      - pipeline/ops/raster.py
      - pipeline/runtime/__init__.py
      - pipeline/runtime/atomic.py
      - pipeline/runtime/numerics.py
      - pipeline/synth
      # the files the data params point at (stages/prepare.py RAW_INPUT_PARAMS)
      - ${data.hulls}
      - ${data.pascal3d.train_json}
      - ${data.pascal3d.val_json}
      - ${data.pascal3d.image_root}
      - ${data.extra_labeled}
    params:
      - data
    outs:
      - data/prepared

  baseline:
    cmd: >-
      python -m pph baseline --no-progress
      --train-data data/prepared/train.parquet --test-data data/prepared/test.parquet
      --metrics-out reports/baseline/metrics.json --detail-out reports/baseline/per_category.json
      --predictions-out data/baseline/predictions.parquet
    deps:
      - stages/__init__.py
      - stages/baseline.py
      - pph/__init__.py
      - pph/__main__.py
      - pph/cli.py
      - pph/config.py
      - pph/data.py
      - pph/options.py
      - pipeline/__init__.py
      - pipeline/args
      - pipeline/data
      - pipeline/errors.py
      - pipeline/eval
      - pipeline/hulls
      - pipeline/ops
      - pipeline/runtime
      - pipeline/synth
      - data/prepared
    params:
      - data
    outs:
      - data/baseline/predictions.parquet
      - reports/baseline/per_category.json:
          cache: false
    metrics:
      - reports/baseline/metrics.json:
          cache: false

  train_r0:
    cmd: >-
      ${launcher} -m pph train -r r0 --no-progress --data data/prepared/train.parquet
      --out models/r0/model.pt --curve reports/r0/train_log.csv
    deps:
      - stages/__init__.py
      - stages/train.py
      - pph/__init__.py
      - pph/__main__.py
      - pph/build.py
      - pph/cli.py
      - pph/config.py
      - pph/data.py
      - pph/options.py
      - pipeline/__init__.py
      - pipeline/args
      - pipeline/data
      - pipeline/errors.py
      - pipeline/hulls
      - pipeline/nets
      - pipeline/ops
      - pipeline/pseudo/__init__.py
      - pipeline/pseudo/io.py
      - pipeline/pseudo/search.py
      - pipeline/pseudo/store.py
      - pipeline/pseudo/visibility.py
      - pipeline/runtime
      - pipeline/synth
      - pipeline/train
      - data/prepared/train.parquet
    params:
      - data
      - model
      - train
    outs:
      - models/r0/model.pt
    plots:
      - reports/r0/train_log.csv:
          cache: false
          x: epoch
          y: loss_total

  evaluate_r0:
    cmd: >-
      python -m pph evaluate -r r0 --no-progress --model models/r0/model.pt
      --train-data data/prepared/train.parquet --test-data data/prepared/test.parquet
      --metrics-out reports/r0/metrics.json --detail-out reports/r0/per_category.json
      --predictions-out data/r0/predictions.parquet
    deps:
      - stages/__init__.py
      - stages/evaluate.py
      - pph/__init__.py
      - pph/__main__.py
      - pph/build.py
      - pph/cli.py
      - pph/config.py
      - pph/data.py
      - pph/options.py
      - pipeline/__init__.py
      - pipeline/args
      - pipeline/data
      - pipeline/errors.py
      - pipeline/eval
      - pipeline/hulls
      - pipeline/nets
      - pipeline/ops
      - pipeline/runtime
      - pipeline/synth
      - pipeline/train
      - models/r0/model.pt
      - data/prepared
    params:
      - data
      - model
      - evaluate
      - train.device
      - train.num_threads
      - train.full_labels_no_segmentation
    outs:
      - data/r0/predictions.parquet
      - reports/r0/per_category.json:
          cache: false
    metrics:
      - reports/r0/metrics.json:
          cache: false

  infer:
    foreach: ${recursions}
    do:
      cmd: >-
        ${launcher} -m pph infer -r ${key} --no-progress --model models/${item.prev}/model.pt
        --data data/prepared/train.parquet --out data/${key}/mc
      deps:
        - stages/__init__.py
        - stages/infer.py
        - pph/__init__.py
        - pph/__main__.py
        - pph/build.py
        - pph/cli.py
        - pph/config.py
        - pph/data.py
        - pph/options.py
        - pipeline/__init__.py
        - pipeline/args
        - pipeline/data
        - pipeline/errors.py
        - pipeline/hulls
        - pipeline/nets
        - pipeline/ops
        - pipeline/pseudo/__init__.py
        - pipeline/pseudo/inference.py
        - pipeline/pseudo/io.py
        - pipeline/pseudo/mc.py
        - pipeline/pseudo/store.py
        - pipeline/pseudo/welch.py
        - pipeline/runtime
        - pipeline/synth
        - pipeline/train
        - models/${item.prev}/model.pt
        - data/prepared/train.parquet
      params:
        - data
        - model
        - infer
        - train.device
        - train.num_threads
        - train.full_labels_no_segmentation
      outs:
        - data/${key}/mc

  filter:
    foreach: ${recursions}
    do:
      cmd: >-
        ${launcher} -m pph filter -r ${key} --no-progress --mc data/${key}/mc
        --data data/prepared/train.parquet --out data/${key}/filtered
        --metrics-out reports/${key}/filter.json
      deps:
        - stages/__init__.py
        - stages/filter.py
        - pph/__init__.py
        - pph/__main__.py
        - pph/cli.py
        - pph/config.py
        - pph/data.py
        - pph/options.py
        - pipeline/__init__.py
        - pipeline/args
        - pipeline/data
        - pipeline/errors.py
        - pipeline/eval/__init__.py
        - pipeline/eval/metrics.py
        - pipeline/hulls
        - pipeline/ops/__init__.py
        - pipeline/ops/image_io.py
        - pipeline/ops/raster.py
        - pipeline/pseudo
        - pipeline/runtime
        - pipeline/synth
        - data/${key}/mc
        - data/prepared/train.parquet
      params:
        - data
        - filter
      outs:
        - data/${key}/filtered
        - reports/${key}/filter.json:
            cache: false

  search:
    foreach: ${recursions}
    do:
      cmd: >-
        ${launcher} -m pph search -r ${key} --no-progress --mc data/${key}/mc
        --labels data/${key}/filtered --data data/prepared/train.parquet
        --out data/${key}/targets --metrics-out reports/${key}/search.json
      deps:
        - stages/__init__.py
        - stages/search.py
        - pph/__init__.py
        - pph/__main__.py
        - pph/cli.py
        - pph/config.py
        - pph/data.py
        - pph/options.py
        - pipeline/__init__.py
        - pipeline/args
        - pipeline/data
        - pipeline/errors.py
        - pipeline/eval/__init__.py
        - pipeline/eval/metrics.py
        - pipeline/hulls
        - pipeline/ops/__init__.py
        - pipeline/ops/image_io.py
        - pipeline/ops/raster.py
        - pipeline/pseudo
        - pipeline/runtime
        - pipeline/synth
        - data/${key}/mc
        - data/${key}/filtered
        - data/prepared/train.parquet
      params:
        - data
        - search
      outs:
        - data/${key}/targets
        - reports/${key}/search.json:
            cache: false

  train:
    foreach: ${recursions}
    do:
      cmd: >-
        ${launcher} -m pph train -r ${key} --no-progress --data data/prepared/train.parquet
        --init models/${item.prev}/model.pt --labels data/${key}/filtered
        --targets data/${key}/targets --out models/${key}/model.pt
        --curve reports/${key}/train_log.csv
      deps:
        - stages/__init__.py
        - stages/train.py
        - pph/__init__.py
        - pph/__main__.py
        - pph/build.py
        - pph/cli.py
        - pph/config.py
        - pph/data.py
        - pph/options.py
        - pipeline/__init__.py
        - pipeline/args
        - pipeline/data
        - pipeline/errors.py
        - pipeline/hulls
        - pipeline/nets
        - pipeline/ops
        - pipeline/pseudo/__init__.py
        - pipeline/pseudo/io.py
        - pipeline/pseudo/search.py
        - pipeline/pseudo/store.py
        - pipeline/pseudo/visibility.py
        - pipeline/runtime
        - pipeline/synth
        - pipeline/train
        - data/prepared/train.parquet
        - models/${item.prev}/model.pt
        - data/${key}/filtered
        - data/${key}/targets
      params:
        - data
        - model
        - train
        - search.online
        - search.online_every
        - search.online_start_epoch
        - search.n_candidates
        - search.sigma
        - search.seed
      outs:
        - models/${key}/model.pt
      plots:
        - reports/${key}/train_log.csv:
            cache: false
            x: epoch
            y: loss_total

  evaluate:
    foreach: ${recursions}
    do:
      cmd: >-
        python -m pph evaluate -r ${key} --no-progress --model models/${key}/model.pt
        --train-data data/prepared/train.parquet --test-data data/prepared/test.parquet
        --metrics-out reports/${key}/metrics.json --detail-out reports/${key}/per_category.json
        --predictions-out data/${key}/predictions.parquet
      deps:
        - stages/__init__.py
        - stages/evaluate.py
        - pph/__init__.py
        - pph/__main__.py
        - pph/build.py
        - pph/cli.py
        - pph/config.py
        - pph/data.py
        - pph/options.py
        - pipeline/__init__.py
        - pipeline/args
        - pipeline/data
        - pipeline/errors.py
        - pipeline/eval
        - pipeline/hulls
        - pipeline/nets
        - pipeline/ops
        - pipeline/runtime
        - pipeline/synth
        - pipeline/train
        - models/${key}/model.pt
        - data/prepared
      params:
        - data
        - model
        - evaluate
        - train.device
        - train.num_threads
        - train.full_labels_no_segmentation
      outs:
        - data/${key}/predictions.parquet
        - reports/${key}/per_category.json:
            cache: false
      metrics:
        - reports/${key}/metrics.json:
            cache: false

  report:
    # Depends on the whole data/ directory, i.e. on every stage writing below it (every
    # recursion's mc/filtered/targets and each evaluate's predictions, which are written
    # together with reports/<rK>/metrics.json), whatever the number of recursions.
    cmd: python -m pph report --no-progress --data-dir data --out reports
    deps:
      - stages/__init__.py
      - stages/report.py
      - pph/__init__.py
      - pph/__main__.py
      - pph/cli.py
      - pph/config.py
      - pph/data.py
      - pph/options.py
      - pipeline/__init__.py
      - pipeline/args
      - pipeline/data
      - pipeline/errors.py
      - pipeline/eval
      - pipeline/hulls
      - pipeline/ops/__init__.py
      - pipeline/ops/coords.py
      - pipeline/ops/image_io.py
      - pipeline/ops/raster.py
      - pipeline/pseudo/__init__.py
      - pipeline/pseudo/io.py
      - pipeline/pseudo/store.py
      - pipeline/report/__init__.py
      - pipeline/report/charts.py
      - pipeline/report/figures.py
      - pipeline/report/gallery.py
      - pipeline/report/summary.py
      - pipeline/report/tables.py
      - pipeline/runtime
      - pipeline/synth
      - data
    params:
      - data
      - report
      - recursions
    outs:
      - reports/summary.md:
          cache: false
      - reports/summary.json:
          cache: false
    plots:
      # image plots (`dvc plots show`): per recursion the steps of the pseudo-labelling for a
      # fixed set of unlabeled samples, the same samples across recursions, metrics vs recursion
      - reports/galleries
      - reports/recursions.csv:
          cache: false
          x: recursion
          y: mpjpe
