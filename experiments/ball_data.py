"""The ball model on real recorded balls: issue 15's held-out protocol
(:mod:`ttrl.physics.protocol`), printed per shared recording file.

    PYTHONPATH=$PWD python experiments/ball_data.py [--model NAME] [--out f.json]
        [--cv FOLDS] [--diagnose]

``--cv FOLDS``: the protocol inside the first half of each file only (``cross_validate``:
where the choices are made); ``--diagnose``: also split the 30 ms error (a reference state
from the samples up to 15 ms before the bounce; ``run_split``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

import numpy as np
import torch

from ttrl.physics.data import RECORDINGS
from ttrl.physics.protocol import MODELS, cross_validate, run_file


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", choices=MODELS, default="spin")
    parser.add_argument("--out", help="write the results as JSON here")
    parser.add_argument("--cv", type=int, default=0, help="cross-validate on the first half")
    parser.add_argument("--diagnose", action="store_true", help="split the 30 ms error")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.cv:
        results = [
            cross_validate(name, args.model, args.cv, diagnose=args.diagnose) for name in RECORDINGS
        ]
    else:
        results = [run_file(name, args.model, diagnose=args.diagnose) for name in RECORDINGS]
    for r in results:
        s = r.summary()
        cells = [
            f"{k}: {v['median_mm']:.1f} / {v['p90_mm']:.1f} mm (n={v['n']})"
            for k, v in s.items()
            if isinstance(v, dict) and "median_mm" in v
        ]
        bt = s["bounce_time"]
        assert isinstance(bt, dict)
        cells.append(
            f"bounce time: {bt['median_ms']:.1f} / {bt['p90_ms']:.1f} ms" if bt["n"] else "-"
        )
        if r.fit_error:
            cells = [f"fit refused: {r.fit_error}"]
        print(f"{r.name} [{r.model}] fit {r.n_fit} test {r.n_test}: " + "; ".join(cells))
        if r.fold_errors and not r.fit_error:  # (all refused: fit_error names each fold)
            for fold, err in r.fold_errors:
                print(f"  fold {fold} of {r.folds}: fit refused: {err}")
            print(f"  the numbers above are from the other {r.folds - len(r.fold_errors)} folds")
        print(f"  fitted {r.fitted}; left out {r.left_out}")
        for key, vals in r.diagnostics.items():
            a = np.asarray(vals)
            if a.ndim == 1:
                print(f"  {key}: median {np.median(a):.1f} mm, p90 {np.percentile(a, 90):.1f}")
            else:
                print(f"  {key}: mean {a.mean(0).round(1)} std {a.std(0).round(1)} mm")
    if args.out:
        with open(args.out, "w") as f:
            json.dump([asdict(r) | {"summary": r.summary()} for r in results], f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
