"""TensorBoard logging of a run: one TensorBoard run per job, with its final results as
HParams metrics.

TorchRL's :class:`~torchrl.record.loggers.TensorboardLogger` with two changes:
- a resumed run opens its writer with ``purge_step`` = the checkpoint's episode + 1, so the
  points logged after the checkpoint by the killed process are hidden and none appear twice;
- :meth:`RunLogger.log_results` writes the HParams summaries (config + final metrics) into the
  run's own event file, instead of ``SummaryWriter.add_hparams``' extra sub-run named by a
  time stamp (whose metric values the HParams table could not see).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

from torchrl.record.loggers import TensorboardLogger


class RunLogger(TensorboardLogger):
    """``TensorboardLogger`` writing to ``log_dir/exp_name``.

    Args:
        exp_name: sub-folder of ``log_dir`` (the TensorBoard run's name).
        log_dir: the run directory.
        purge_step: first step to hide from earlier event files (None: hide nothing).
    """

    def __init__(self, exp_name: str, log_dir: str, purge_step: int | None = None) -> None:
        self._purge_step = purge_step
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self) -> Any:
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(
            log_dir=os.path.join(self.log_dir, self.exp_name), purge_step=self._purge_step
        )

    def log_results(
        self, hparams: Mapping[str, Any], metrics: Mapping[str, float], step: int
    ) -> None:
        """The run's config as HParams with its final ``metrics`` (also logged as scalars at
        ``step``; the HParams table reads their values), all in this run's event file."""
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        w = self.experiment
        exp, ssi, sei = hparams_summary(dict(hparams), dict(metrics))
        for summary in (exp, ssi, sei):
            w.file_writer.add_summary(summary)
        for k, v in metrics.items():
            w.add_scalar(k, v, global_step=step)

    def log_figure(self, name: str, figure: Any, step: int) -> None:
        """A matplotlib figure as an image (closed afterwards)."""
        self.experiment.add_figure(name, figure, global_step=step, close=True)

    def flush(self) -> None:
        self.experiment.flush()
