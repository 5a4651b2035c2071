"""``tracker-calibrate``: not built yet; says so instead of pretending to work."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tracker-calibrate",
        description="Calibrate the ceiling camera: markers, intrinsics, floor, check. NOT BUILT YET.",
    )
    parser.add_argument("command", nargs="?", choices=("markers", "intrinsics", "floor", "check"))
    parser.parse_args(argv)
    print("tracker-calibrate is not built yet: the camera tracker is a later issue.", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
