# The semi-supervised benchmark's plan: its experiments, in the order `pph benchmark run`
# queues them (most needed first). `pph benchmark plan` prints each one's `dvc exp run` line,
# `pph benchmark report` renders reports/benchmark.md from their results
# (pph/tools/bench_plan.py reads and checks this file).
#
# Every experiment is one named DVC experiment from the committed HEAD:
#   dvc exp run -n NAME -S <every key of profiles/PROFILE.yaml> -S data.labeled_fraction=F
#       [-S train.epochs=<r0_epochs[F]>] -S <overrides> [-S <seed keys>] [TARGETS]
# each key once (a later one replaces an earlier one); a key params.yaml lacks (an added
# recursion) goes as a Hydra addition, `++key=value`.
#
# Fields of an experiment:
#   name              the DVC experiment's name (`dvc exp show`, `dvc exp diff A B`)
#   group             fraction | ablation | seed | training | seed-self-training | lever-seed |
#                     label-base | label-suggested | label-random | label-ablation: where the
#                     report puts it (pipeline/report/study.py, .seeds, .label_choice)
#   label             what a reader sees in the report's tables
#   labeled_fraction  data.labeled_fraction
#   seed              0 unless given; K > 0 also sets data.seed, train.seed, infer.seed and
#                     search.seed to K (after the overrides)
#   overrides         its own `key=value` settings beyond the profile (DVC's -S syntax)
#   targets           the stages it reproduces (default: the whole DAG)
#   repeats           group lever-seed only: the ablation it repeats at another seed (same
#                     labeled_fraction and overrides)
# A list used more than once is a YAML anchor (&name) and its aliases (*name).

profile: benchmark          # profiles/benchmark.yaml: the benchmark's pinned settings
ablation_fraction: 0.1      # the labeled share of the ablations and the seed runs
reference: bench-f10        # the full method at ablation_fraction: what the ablations face
self_training: bench-no-search  # plain self-training (no search): the claim's baseline
# Recursion 0's budget below 100 % labels, in epochs (of the profile's steps_per_epoch): the
# budget of lowest validation 2D L2 on that fraction's learning curve (`pph benchmark curve`,
# reports/benchmark/curves/). The 100 % model and every recursion train for the profile's
# train.epochs / recursion_epochs, the budget whose doubling changes the 100 % model's
# validation 2D L2 by less than 0.05 (pph/tools/benchmark.py CONVERGED).
r0_epochs:
  0.05: 40
  0.1: 20
  0.5: 80

experiments:
  - name: bench-f10
    group: fraction
    label: full method
    labeled_fraction: 0.1
  - name: bench-f100
    group: fraction
    label: 100 % labels
    labeled_fraction: 1.0
    targets: [evaluate_r0]
  - name: bench-no-search
    group: ablation
    label: no search (plain self-training)
    labeled_fraction: 0.1
    overrides: &no-search [search.enabled=false]
  - name: bench-seed1
    group: seed
    label: full method, seed 1
    labeled_fraction: 0.1
    seed: 1
  - name: bench-no-search-seed1
    group: seed-self-training
    label: plain self-training, seed 1
    labeled_fraction: 0.1
    seed: 1
    overrides: *no-search
  - name: bench-seed2
    group: seed
    label: full method, seed 2
    labeled_fraction: 0.1
    seed: 2
  - name: bench-no-search-seed2
    group: seed-self-training
    label: plain self-training, seed 2
    labeled_fraction: 0.1
    seed: 2
    overrides: *no-search
  - name: bench-no-seg-balance
    group: ablation
    label: unbalanced segmentation loss on pseudo-labels (the previous default)
    labeled_fraction: 0.1
    overrides: &no-seg-balance [train.balance_unlabeled_seg=false]
  - name: bench-no-seg-balance-seed1
    group: lever-seed
    label: unbalanced segmentation loss on pseudo-labels (the previous default), seed 1
    labeled_fraction: 0.1
    seed: 1
    overrides: *no-seg-balance
    repeats: bench-no-seg-balance
  - name: bench-no-seg-balance-seed2
    group: lever-seed
    label: unbalanced segmentation loss on pseudo-labels (the previous default), seed 2
    labeled_fraction: 0.1
    seed: 2
    overrides: *no-seg-balance
    repeats: bench-no-seg-balance
  - name: bench-online
    group: ablation
    label: online search (paper), from mid-training
    labeled_fraction: 0.1
    # the paper's online search, from the middle of each recursion's training (half the
    # profile's train.recursion_epochs: a fresh start searches around noise at first,
    # reports/benchmark_notes.md)
    overrides: [search.online=true, search.online_start_epoch=40]
  - name: bench-no-agreement
    group: ablation
    label: no plane agreement
    labeled_fraction: 0.1
    overrides: &no-agreement [filter.use_agreement=false]
  - name: bench-no-agreement-seed1
    group: lever-seed
    label: no plane agreement, seed 1
    labeled_fraction: 0.1
    seed: 1
    overrides: *no-agreement
    repeats: bench-no-agreement
  - name: bench-no-agreement-seed2
    group: lever-seed
    label: no plane agreement, seed 2
    labeled_fraction: 0.1
    seed: 2
    overrides: *no-agreement
    repeats: bench-no-agreement
  - name: bench-alpha-decay
    group: ablation
    label: Welch level x 0.2 per recursion (0.05, 0.01, 0.002)
    labeled_fraction: 0.1
    overrides: [infer.alpha_decay=0.2]
  - name: bench-f05
    group: fraction
    label: full method
    labeled_fraction: 0.05
  - name: bench-f50
    group: fraction
    label: full method
    labeled_fraction: 0.5
  - name: bench-single-step
    group: ablation
    label: search as one step, sigma 0.01 (paper)
    labeled_fraction: 0.1
    overrides: [search.n_rounds=1, search.sigma=0.01]
  - name: bench-no-mc
    group: ablation
    label: no MC-dropout certainty
    labeled_fraction: 0.1
    overrides: [filter.use_mc=false]
  - name: bench-no-visibility
    group: ablation
    label: no visibility reasoning
    labeled_fraction: 0.1
    overrides: &no-visibility [filter.use_visibility=false]
  - name: bench-no-coordconv
    group: ablation
    label: no CoordConv
    labeled_fraction: 0.1
    overrides: [model.coordconv=false]
  # the previous default of the recursions, beside the default at 5, 10 and 50 %: fine-tune
  # the previous model for a quarter of the profile's train.recursion_epochs at lr 1e-4
  - name: bench-finetune
    group: training
    label: &finetune-label recursions fine-tune the previous model (20 epochs, lr 1e-4)
    labeled_fraction: 0.1
    overrides: &finetune
      - train.fresh_start_each_recursion=false
      - train.recursion_epochs=20
      - train.recursion_lr=0.0001
  - name: bench-finetune-f05
    group: training
    label: *finetune-label
    labeled_fraction: 0.05
    overrides: *finetune
  - name: bench-finetune-f50
    group: training
    label: *finetune-label
    labeled_fraction: 0.5
    overrides: *finetune
  - name: bench-no-visibility-seed1
    group: lever-seed
    label: no visibility reasoning, seed 1
    labeled_fraction: 0.1
    seed: 1
    overrides: *no-visibility
    repeats: bench-no-visibility
  - name: bench-no-visibility-seed2
    group: lever-seed
    label: no visibility reasoning, seed 2
    labeled_fraction: 0.1
    seed: 2
    overrides: *no-visibility
    repeats: bench-no-visibility
  # recursions after params.yaml's r1..r3, each after the one before (keys params.yaml
  # lacks: Hydra additions)
  - name: bench-r5
    group: ablation
    label: "five recursions (r4, r5 added: the paper's convergence check)"
    labeled_fraction: 0.1
    overrides: &five-recursions [recursions.r4.prev=r3, recursions.r5.prev=r4]
  - name: bench-r5-seed1
    group: lever-seed
    label: "five recursions (r4, r5 added: the paper's convergence check), seed 1"
    labeled_fraction: 0.1
    seed: 1
    overrides: *five-recursions
    repeats: bench-r5
  - name: bench-r5-seed2
    group: lever-seed
    label: "five recursions (r4, r5 added: the paper's convergence check), seed 2"
    labeled_fraction: 0.1
    seed: 2
    overrides: *five-recursions
    repeats: bench-r5
  - name: bench-oracle-search
    group: ablation
    label: ground-truth segmentation for the search only (a ceiling, not the method)
    labeled_fraction: 0.1
    overrides: [filter.oracle_labels=search]
  - name: bench-oracle-labels
    group: ablation
    label: >-
      ground-truth segmentation for the search and the segmentation branch (a ceiling, not
      the method)
    labeled_fraction: 0.1
    overrides: [filter.oracle_labels=all]
  # Which images to label next (pph suggest; README "Which images to label next"): the same
  # 10 % label budget in two arms on the same 5 % base per seed, recursion 0 at the 10 %
  # budget (r0_epochs[0.1]). The order matters: run a seed's base (bench-f05 for seed 0),
  # then `pph suggest -r r3 --rev <base> --count 50 --out reports/benchmark/suggest/seedK`
  # and `... --strategy random --seed K --out reports/benchmark/suggest/seedK-random`, commit
  # both CSVs, then the two arms (they read the committed CSV: data.extra_labeled).
  - name: bench-f05-seed1
    group: label-base
    label: 5 % labels, seed 1 (the base pph suggest ranks)
    labeled_fraction: 0.05
    seed: 1
  - name: bench-f05-seed2
    group: label-base
    label: 5 % labels, seed 2 (the base pph suggest ranks)
    labeled_fraction: 0.05
    seed: 2
  - name: bench-suggest
    group: label-suggested
    label: 5 % + 5 % chosen by pph suggest
    labeled_fraction: 0.05
    overrides: [train.epochs=20, data.extra_labeled=reports/benchmark/suggest/seed0/suggested.csv]
  - name: bench-extra-random
    group: label-random
    label: 5 % + 5 % at random
    labeled_fraction: 0.05
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed0-random/suggested.csv]
  - name: bench-suggest-seed1
    group: label-suggested
    label: 5 % + 5 % chosen by pph suggest, seed 1
    labeled_fraction: 0.05
    seed: 1
    overrides: [train.epochs=20, data.extra_labeled=reports/benchmark/suggest/seed1/suggested.csv]
  - name: bench-extra-random-seed1
    group: label-random
    label: 5 % + 5 % at random, seed 1
    labeled_fraction: 0.05
    seed: 1
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed1-random/suggested.csv]
  - name: bench-suggest-seed2
    group: label-suggested
    label: 5 % + 5 % chosen by pph suggest, seed 2
    labeled_fraction: 0.05
    seed: 2
    overrides: [train.epochs=20, data.extra_labeled=reports/benchmark/suggest/seed2/suggested.csv]
  - name: bench-extra-random-seed2
    group: label-random
    label: 5 % + 5 % at random, seed 2
    labeled_fraction: 0.05
    seed: 2
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed2-random/suggested.csv]
  # Which score part hurts (seed 0): the suggested arm again with one part's weight at 0; the
  # CSVs come from `pph benchmark suggest --seed 0 --ablations` (bench-f05's r3). Not the
  # scarcity part: the base's labels are category-balanced, so it is 0 for every sample.
  - name: bench-suggest-no-uncertain
    group: label-ablation
    label: 5 % + 5 % by pph suggest without the uncertain-pixel part
    labeled_fraction: 0.05
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed0-no-uncertain/suggested.csv]
  - name: bench-suggest-no-rejected
    group: label-ablation
    label: 5 % + 5 % by pph suggest without the rejected-pixel part
    labeled_fraction: 0.05
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed0-no-rejected/suggested.csv]
  - name: bench-suggest-no-disagreement
    group: label-ablation
    label: 5 % + 5 % by pph suggest without the target-disagreement part
    labeled_fraction: 0.05
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed0-no-disagreement/suggested.csv]
  # The part whose drop helped seed 0 (bench-suggest-no-uncertain) dropped on seed 2 too: the
  # CSV from `pph benchmark suggest --seed 2 --ablations` (bench-f05-seed2's r3).
  - name: bench-suggest-no-uncertain-seed2
    group: label-ablation
    label: 5 % + 5 % by pph suggest without the uncertain-pixel part, seed 2
    labeled_fraction: 0.05
    seed: 2
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed2-no-uncertain/suggested.csv]
  # Both pixel parts dropped (seed 2), after dropping either one alone took seed 0 from 15.39
  # to the random arm's 13.75 or below: the target disagreement alone (scarcity orders nothing
  # here). The CSV from `pph benchmark suggest --seed 2 --ablations`.
  - name: bench-suggest-no-pixels-seed2
    group: label-ablation
    label: 5 % + 5 % by pph suggest without the uncertain- and rejected-pixel parts, seed 2
    labeled_fraction: 0.05
    seed: 2
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed2-no-uncertain-rejected/suggested.csv]
  # Typical first (seed 2, one seed: a pilot of the next lever): the typicality part alone
  # with an equal share per category, the turn active learning at small budgets reports
  # (Hacohen, Dekel and Weinshall, ICML 2022); the CSV comes from `pph benchmark suggest
  # --seed 2 --typical` (bench-f05-seed2's r3). Compared with bench-suggest-seed2 and
  # bench-extra-random-seed2.
  - name: bench-suggest-typical-seed2
    group: label-ablation
    label: 5 % + 5 % by pph suggest, typicality alone, 10 per category, seed 2
    labeled_fraction: 0.05
    seed: 2
    overrides: [train.epochs=20,
                data.extra_labeled=reports/benchmark/suggest/seed2-typical/suggested.csv]
