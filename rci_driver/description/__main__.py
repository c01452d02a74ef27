"""`python -m rci_driver.description --model xMate3 --prefix left_ [--tcp X Y Z QX QY QZ QW]`:
print the URDF (a file for RViz, MoveIt's setup assistant, or check_urdf)."""

from __future__ import annotations

import argparse
import sys

from rci_driver.description.urdf import urdf
from rci_driver.geometry import xyz_quat_to_pose
from rci_driver.spec import MODELS


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rci_driver.description", description=__doc__)
    ap.add_argument("--model", required=True, choices=MODELS, help="robot model")
    ap.add_argument("--prefix", default="", help="prefix of every joint and link name")
    ap.add_argument("--tcp", type=float, nargs=7, metavar=("X", "Y", "Z", "QX", "QY", "QZ", "QW"),
                    help="tool: TCP in the flange frame, m and quaternion (default: the flange)")
    a = ap.parse_args(argv)
    try:
        tool = None if a.tcp is None else xyz_quat_to_pose(a.tcp[:3], a.tcp[3:])
        sys.stdout.write(urdf(a.model, a.prefix, tool))
    except ValueError as e:
        ap.error(str(e))
    return 0


if __name__ == "__main__":
    sys.exit(main())
