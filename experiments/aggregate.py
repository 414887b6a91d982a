"""Turn a sweep directory into its results table (``ttrl.training.aggregate``).

    python experiments/aggregate.py multirun/table3/<date>               # table3.md / .csv there
    python experiments/aggregate.py multirun/table3/<date> --out results/

The rows, the paper's numbers, the targets, the learning curves and the rates against sigma
(``table``, ``curves`` and ``sigma_bins`` nodes) come from the sweep's own ``multirun.yaml``
(the config it ran with) or,
with ``--table NAME``, from ``+experiment=NAME`` (``conf/experiment/NAME.yaml``).
``experiments/reproduce.py`` runs this step itself at the end of its sweep.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from omegaconf import OmegaConf

from ttrl.training.aggregate import aggregate_sweep, experiment_node, node


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path, help="a Hydra sweep directory")
    parser.add_argument(
        "--table", help="experiment whose table and curves to use (default: the sweep's)"
    )
    parser.add_argument("--out", type=Path, help="where to write the tables (default: sweep_dir)")
    args = parser.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"error: sweep directory not found: {args.sweep_dir}", file=sys.stderr)
        return 2
    multirun = args.sweep_dir / "multirun.yaml"
    keys = ("table", "curves", "sigma_bins")
    if args.table:
        table, curves, bins = (experiment_node(args.table, k) for k in keys)
    elif multirun.is_file():
        cfg = OmegaConf.load(multirun)
        table, curves, bins = (node(cfg, k) for k in keys)
    else:
        table = curves = bins = None
    if table is None and curves is None and bins is None:
        print(
            f"error: {args.sweep_dir} has no multirun.yaml with a table; pass --table table3",
            file=sys.stderr,
        )
        return 2
    table = aggregate_sweep(
        args.sweep_dir, table or {"name": "runs"}, args.out, curves=curves, sigma_bins=bins
    )
    return 1 if table.failed else 0


if __name__ == "__main__":
    sys.exit(main())
