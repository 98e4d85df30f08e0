"""The application: the CLI, the Python API, the launcher and its zygote, the Ray backend, and
the play and plot commands. Nothing below imports it."""
