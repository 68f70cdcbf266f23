"""Stage example-robot-data's descriptions for the GPU machine, which has no example-robot-data:

    python benchmarks/stage_robot_data.py            # -> .device_robots/ (20 MB; kept out of git)

A device call then carries ``.device_robots`` and sets ``ASAP_ROBOTICS_ROBOT_DATA`` to it
(``benchmarks/device_session.py`` does so when the folder is there).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import robots  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=os.path.join(ROOT, ".device_robots"), help="default: .device_robots")
    args = p.parse_args(argv)
    try:
        copies = robots.stage_robot_data(pathlib.Path(args.out))
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    size = sum(f.stat().st_size for copy in copies for f in copy.rglob("*") if f.is_file())
    print(f"staged {', '.join(c.name for c in copies)} in {args.out} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
