"""Shared code of every process: config, models, losses, wire, checkpoints, CLI."""
