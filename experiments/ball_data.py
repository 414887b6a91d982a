"""The ball model on real recorded balls: issue 15's held-out protocol
(:mod:`ttrl.physics.protocol`), printed per shared recording file.

    PYTHONPATH=$PWD python experiments/ball_data.py [--model paper|spinless|spin] [--out f.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

import torch

from ttrl.physics.data import RECORDINGS
from ttrl.physics.protocol import MODELS, run_file


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", choices=MODELS, default="spin")
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    results = [run_file(name, args.model) for name in RECORDINGS]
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
        print(f"  fitted {r.fitted}; left out {r.left_out}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump([asdict(r) | {"summary": r.summary()} for r in results], f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
