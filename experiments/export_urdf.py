"""Write the arm's URDF (generated from its DH table, the one robot description) to a file.

    python experiments/export_urdf.py              # paper_arm.urdf from conf/robot/paper_arm.yaml
    python experiments/export_urdf.py --robot paper_arm --out arm.urdf

The file loads in PyBullet (``loadURDF``), pytorch-kinematics (``build_serial_chain_from_urdf``)
and ROS tools; its base link is DH frame 0 (place it at the config's ``base_position``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ttrl.training.cli import fail


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="paper_arm", help="conf/robot/<name>.yaml")
    ap.add_argument("--out", default=None, help="output file (default <robot>.urdf)")
    args = ap.parse_args(argv)
    from ttrl.kinematics import Arm
    from ttrl.training.store import load_config

    try:
        arm = Arm.from_config(load_config("robot", args.robot))
    except (FileNotFoundError, ValueError) as err:
        fail(f"--robot: {err}")
    out = Path(args.out or f"{args.robot}.urdf")
    text = arm.urdf()
    try:
        out.write_text(text)
    except OSError as err:
        fail(f"--out {out}: {err.strerror or err}")
    print(f"{out}: {arm.n_joints} revolute joints ({', '.join(arm.joint_names)}) + racket link")
    return out


if __name__ == "__main__":
    main(sys.argv[1:])
