"""A model acting in a vector env: the stepping loop rollouts and evaluations share, and the
evaluation of a policy over whole episodes."""
