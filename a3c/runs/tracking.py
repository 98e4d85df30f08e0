"""Experiment tracking beside TensorBoard: ``--wandb PROJECT`` mirrors the learner's metrics
rows, the resolved config and the final summary to a Weights & Biases run (as cleanrl's
``--track``). ``WANDB_MODE=offline`` keeps everything in the run folder (``wandb sync`` uploads
it later); the optional extra ``wandb`` installs the package."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from a3c.errors import UserError


class WandbTracker:
    """One W&B run per learner run; a resumed run continues the same W&B run (its run id)."""

    def __init__(self, project: str, *, run_id: str, name: str, config: dict[str, Any],
                 folder: Path):
        if importlib.util.find_spec("wandb") is None:
            raise UserError("--wandb needs the wandb package: pip install 'a3c-zmq[wandb]'")
        import wandb  # an optional extra: pip install 'a3c-zmq[wandb]'

        try:
            self.run = wandb.init(project=project, id=run_id, name=name, config=config,
                                  dir=str(folder), resume="allow")
        except Exception as e:  # no login, no network, a bad project name...
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise UserError(f"--wandb {project}: wandb did not start ({first}); log in with "
                            "`wandb login`, or set WANDB_MODE=offline to keep the run "
                            "here") from None

    def log(self, values: dict[str, float], step: int) -> None:
        """One metrics row (finite values only), at its env step."""
        self.run.log(values, step=step)

    def finish(self, summary: dict[str, Any]) -> None:
        for key, value in summary.items():
            if isinstance(value, (int, float, str, bool)) or value is None:
                self.run.summary[key] = value
        self.run.finish()
