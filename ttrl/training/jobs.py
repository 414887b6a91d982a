"""One job of a results sweep (``experiments/reproduce.py``): train and evaluate (Table III,
:func:`~ttrl.training.run.run_training`) or, with a ``job`` node, fine-tune or evaluate a
nominal-trained agent in the job's world (Table IV in simulation, Fig. 6;
:func:`~ttrl.training.finetune.run_finetune`).

A ``job`` node (``conf/experiment/t4_*.yaml``, ``fig6_*.yaml``):

    job:
      kind: finetune           # train (the default without a job node) | finetune
      parent: hybrid_rl_1500   # the nominal-trained row (conf/experiment/<parent>.yaml)
      episodes: 200            # fine-tuning balls (0: evaluate the parent as it is)

The parent of seed k is ``<nominal.sweep>/<parent>_seed<k>/checkpoint.pt`` of a finished
Table III sweep (``nominal.sweep``, null: none), else it is trained once per seed into
``<this sweep>/nominal/<parent>_seed<k>/`` in the nominal world (``conf/env/default.yaml``;
``+experiment=<parent>`` composed by Hydra), the jobs of one seed waiting for each other on
a lock file.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from ttrl.training.checkpoint import CheckpointError, load_checkpoint
from ttrl.training.problem import merge, plain
from ttrl.training.store import compose

log = logging.getLogger("ttrl")

JOB_KINDS = ("train", "finetune")
NOMINAL_DIR = "nominal"  # fallback parents, inside the sweep directory


def run_job(cfg: Mapping[str, Any], out: str | Path, overrides: Sequence[str] = ()) -> Any:
    """Run one sweep job: the ``job`` node's kind (:data:`JOB_KINDS`), training without one."""
    from ttrl.training.finetune import run_finetune
    from ttrl.training.run import run_training

    cfg = plain(cfg)
    out = Path(out)
    job = cfg.get("job") or {"kind": "train"}
    kind = job.get("kind", "train")
    if kind not in JOB_KINDS:
        raise ValueError(f"job.kind: expected one of {list(JOB_KINDS)}, got {kind!r}")
    task = {k: v for k, v in cfg.items() if k not in ("job", "nominal")}
    if kind == "train":
        return run_training(task, out, overrides)
    episodes = job.get("episodes")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 0:
        raise ValueError(f"job.episodes: expected an int >= 0, got {episodes!r}")
    parent = parent_checkpoint(
        str(job.get("parent")), int(cfg["seed"]), cfg.get("nominal") or {}, out.parent, cfg
    )
    task = {
        **task,
        "checkpoint": str(parent),
        "episodes": episodes,
        "keep_replay": bool(job.get("keep_replay", False)),
        "td3": dict(job.get("td3") or {}),
        "train": {**task["train"], "episodes": episodes},
    }
    return run_finetune(task, out, ())


def parent_checkpoint(
    row: str,
    seed: int,
    nominal: Mapping[str, Any],
    sweep_dir: Path,
    cfg: Mapping[str, Any],
) -> Path:
    """The finished checkpoint of nominal row ``row`` and ``seed``: from the Table III sweep
    ``nominal["sweep"]`` if it holds one, else trained here (once per seed and row) with
    :func:`nominal_config`."""
    parent_cfg = nominal_config(row, seed, nominal, cfg)
    want = int(parent_cfg["train"]["episodes"])
    given = nominal.get("sweep")
    if given:
        path = Path(given) / f"{row}_seed{seed}" / "checkpoint.pt"
        if _finished(path, want):
            log.info(f"parent: {path}")
            return path
        log.info(f"parent: no finished {path} ({want} episodes); training it here")
    run = sweep_dir / NOMINAL_DIR / f"{row}_seed{seed}"
    path = run / "checkpoint.pt"
    with _locked(run / ".lock"):
        if not _finished(path, want):
            from ttrl.training.run import run_training

            log.info(f"parent: training {row} seed {seed} in {run}")
            run_training(parent_cfg, run)
    return path


def nominal_config(
    row: str, seed: int, nominal: Mapping[str, Any], cfg: Mapping[str, Any]
) -> dict[str, Any]:
    """The training config of nominal row ``row`` for ``seed``: Hydra's composition of
    ``+experiment=<row>`` (the running app's Hydra inside a sweep job) in the world
    ``env=<nominal["env"]>`` on the rated arm (a sweep over ``robot.velocity_scale``, Fig. 6,
    evaluates the agent trained with the rated limits), with this job's ``threads`` and
    ``progress``, without evaluation or validation; ``nominal["agent"]`` and
    ``nominal["train"]`` merged on top (a smaller budget for a smoke run)."""
    robot = str((cfg.get("robot") or {}).get("name", "paper_arm"))
    over = [f"+experiment={row}", f"seed={seed}", f"env={nominal.get('env', 'default')}"]
    composed = plain(compose("config", [*over, f"robot={robot}"]))
    job_train = cfg.get("train") or {}
    train = {
        **composed["train"],
        **{k: job_train[k] for k in ("threads", "progress") if k in job_train},
        "eval_episodes": 0,
        "val_every": 0,
    }
    return {
        "agent": merge(composed["agent"], nominal.get("agent") or {}),
        "env": composed["env"],
        "robot": composed["robot"],
        "train": {**train, **(nominal.get("train") or {})},
        "seed": int(seed),
        "device": cfg.get("device", "cpu"),
    }


def _finished(path: Path, episodes: int) -> bool:
    """A run's final checkpoint: it exists and has all ``episodes``."""
    if not path.is_file():
        return False
    try:
        return int(load_checkpoint(path)["episodes"]) >= episodes
    except CheckpointError:
        return False


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created), held by one process of the sweep at a time."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
