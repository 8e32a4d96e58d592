# The PPH pipeline. Recursion 0 bootstraps on labeled samples; each recursion rK of
# params.yaml's `recursions` (rK: {prev: r(K-1)}) turns the previous model's predictions on
# the unlabeled samples into pseudo-labels and retrains:
#   infer@rK -> filter@rK -> search@rK -> train@rK -> evaluate@rK
# Every stage lists its own module and the library code it uses, and exactly the params it
# reads. The stages that can run distributed (train_r0, train, infer, filter, search) start
# with `${launcher}`: `python` in params.yaml; on a cluster e.g.
# `torchrun --standalone --nproc_per_node 8` (README "Scaling out", docs/scaling.md).
stages:
  prepare:
    cmd: python -m stages.cli prepare --out data/prepared
    deps:
      - stages/prepare.py
      - pipeline/data/prepared.py
      - pipeline/data/synthetic.py
      - pipeline/data/pascal3d.py
      - pipeline/data/split.py
      - pipeline/data/png.py
      - pipeline/data/parquet.py
      - pipeline/synth
      - pipeline/hulls
      - pipeline/raster.py
    params:
      - data
    outs:
      - data/prepared

  baseline:
    cmd: >-
      python -m stages.cli evaluate -r baseline --baseline --no-progress
      --metrics-out reports/baseline/metrics.json
      --predictions-out data/baseline/predictions.parquet
    deps:
      - stages/evaluate.py
      - pipeline/evaluation.py
      - pipeline/metrics.py
      - pipeline/data/prepared.py
      - pipeline/checkpoint.py
      - pipeline/coords.py
      - data/prepared
    params:
      - data
    outs:
      - data/baseline/predictions.parquet
    metrics:
      - reports/baseline/metrics.json:
          cache: false

  train_r0:
    cmd: >-
      ${launcher} -m stages.cli train -r r0 --no-progress --out models/r0/model.pt
      --curve reports/r0/train_log.csv
    deps:
      - stages/train.py
      - pipeline/distributed.py
      - stages/build.py
      - pipeline/engine.py
      - pipeline/trainset.py
      - pipeline/data
      - pipeline/checkpoint.py
      - pipeline/coords.py
      - pipeline/losses.py
      - pipeline/nets
      - pipeline/geometry.py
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
      python -m stages.cli evaluate -r r0 --no-progress --model models/r0/model.pt
      --metrics-out reports/r0/metrics.json --predictions-out data/r0/predictions.parquet
    deps:
      - stages/evaluate.py
      - pipeline/evaluation.py
      - pipeline/metrics.py
      - pipeline/data/prepared.py
      - pipeline/checkpoint.py
      - pipeline/coords.py
      - pipeline/engine.py
      - pipeline/nets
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
    metrics:
      - reports/r0/metrics.json:
          cache: false

  infer:
    foreach: ${recursions}
    do:
      cmd: >-
        ${launcher} -m stages.cli infer -r ${key} --no-progress --model models/${item.prev}/model.pt
        --out data/${key}/mc
      deps:
        - stages/infer.py
        - pipeline/distributed.py
        - stages/build.py
        - pipeline/engine.py
        - pipeline/pseudo/mc.py
        - pipeline/pseudo/welch.py
        - pipeline/data
        - pipeline/coords.py
        - pipeline/checkpoint.py
        - pipeline/trainset.py
        - pipeline/nets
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
        ${launcher} -m stages.cli filter -r ${key} --no-progress --mc data/${key}/mc --out data/${key}/filtered
        --metrics-out reports/${key}/filter.json
      deps:
        - stages/filter.py
        - pipeline/distributed.py
        - stages/pseudo_common.py
        - pipeline/pseudolabel.py
        - pipeline/pseudo_metrics.py
        - pipeline/pseudo/visibility.py
        - pipeline/pseudo/agreement.py
        - pipeline/pseudo/mc.py
        - pipeline/raster.py
        - pipeline/data
        - data/${key}/mc
        - data/prepared/train.parquet
      params:
        - data
        - filter
      outs:
        - data/${key}/filtered
      metrics:
        - reports/${key}/filter.json:
            cache: false

  search:
    foreach: ${recursions}
    do:
      cmd: >-
        ${launcher} -m stages.cli search -r ${key} --no-progress --mc data/${key}/mc --labels data/${key}/filtered
        --out data/${key}/targets --metrics-out reports/${key}/search.json
      deps:
        - stages/search.py
        - pipeline/distributed.py
        - stages/pseudo_common.py
        - pipeline/pseudolabel.py
        - pipeline/pseudo_metrics.py
        - pipeline/pseudo/search.py
        - pipeline/raster.py
        - pipeline/data
        - data/${key}/mc
        - data/${key}/filtered
        - data/prepared/train.parquet
      params:
        - data
        - search
      outs:
        - data/${key}/targets
      metrics:
        - reports/${key}/search.json:
            cache: false

  train:
    foreach: ${recursions}
    do:
      cmd: >-
        ${launcher} -m stages.cli train -r ${key} --no-progress --init models/${item.prev}/model.pt
        --labels data/${key}/filtered --targets data/${key}/targets
        --out models/${key}/model.pt --curve reports/${key}/train_log.csv
      deps:
        - stages/train.py
        - pipeline/distributed.py
        - stages/build.py
        - pipeline/engine.py
        - pipeline/trainset.py
        - pipeline/losses.py
        - pipeline/nets
        - pipeline/geometry.py
        - data/prepared/train.parquet
        - models/${item.prev}/model.pt
        - data/${key}/filtered
        - data/${key}/targets
      params:
        - data
        - model
        - train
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
        python -m stages.cli evaluate -r ${key} --no-progress --model models/${key}/model.pt
        --metrics-out reports/${key}/metrics.json
        --predictions-out data/${key}/predictions.parquet
      deps:
        - stages/evaluate.py
        - pipeline/evaluation.py
        - pipeline/metrics.py
        - pipeline/data/prepared.py
        - pipeline/checkpoint.py
        - pipeline/coords.py
        - pipeline/engine.py
        - pipeline/nets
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
      metrics:
        - reports/${key}/metrics.json:
            cache: false

  report:
    # Depends on the whole data/ directory, i.e. on every stage writing below it (every
    # recursion's mc/filtered/targets and each evaluate's predictions, which are written
    # together with reports/<rK>/metrics.json), whatever the number of recursions.
    cmd: python -m stages.cli report --no-progress --out reports
    deps:
      - stages/report.py
      - pipeline/reporting.py
      - pipeline/viz.py
      - data
    params:
      - data
      - report
      - recursions
    outs:
      - reports/galleries
      - reports/summary.md:
          cache: false
    metrics:
      - reports/summary.json:
          cache: false
    plots:
      - reports/recursions.csv:
          cache: false
          x: recursion
          y: mpjpe
