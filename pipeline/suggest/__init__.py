"""Which unlabeled images to label next, from what a recursion already wrote about them.

* :mod:`~pipeline.suggest.score`: the score parts (numpy, one value per sample), their
  rank normalisation and the pose-diverse greedy choice.
* :mod:`~pipeline.suggest.rank`: a recursion's ``mc``, ``filtered`` and ``targets``
  artifacts -> every unlabeled sample's parts, score and rank (:func:`suggest`), and the
  random choice the benchmark compares it with (:func:`random_choice`).

No model runs here: every part is read from the artifacts of the recursion.
"""
