"""A run's files: the run folder and its lock, checkpoints, metrics, the status line and table,
and the optional experiment tracker."""
