"""Tuning: the search space, batched and gradient search, objectives, the estimator registry, Monte-Carlo evaluation, comparison, gains files and the C export."""
