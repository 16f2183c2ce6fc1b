"""Analysis of finished runs: statistics, reports, bandwidth, gait shape, evaluation, fuzzing tallies, TensorBoard."""
