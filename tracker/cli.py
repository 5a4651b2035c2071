"""``tracker-calibrate``: print markers, calibrate intrinsics and the floor, check a calibration.

tracker-calibrate markers --kind robot --ids 1-4 --size 0.07 --output sheets/
tracker-calibrate markers --charuco --output sheets/
tracker-calibrate intrinsics --images calib_images/ --output camera.yaml
tracker-calibrate floor --image FRAME --intrinsics camera.yaml --reference refs.yaml --output calib.yaml
tracker-calibrate check --image FRAME --calibration calib.yaml [--config lab.yaml | --height 0.07] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from .calibration import (
    Board,
    Calibration,
    IntrinsicsResult,
    References,
    calibrate_floor,
    calibrate_intrinsics,
    platform_markers,
)
from .camera import Intrinsics, _read_yaml
from .detect import MarkerDetector
from .errors import TrackerError
from .markers import DEFAULT_DICTIONARY, DICTIONARY_NAMES, MarkerSpec, marker_sheet, save_page
from .pipeline import MarkerTracker
from .sources import IMAGE_SUFFIXES
from .tracks import Tracker


def _ids(text: str) -> list[int]:
    ids: list[int] = []
    for part in text.split(","):
        first, _, last = part.partition("-")
        if not first.isdigit() or (last and not last.isdigit()):
            raise argparse.ArgumentTypeError(f"expected ids like 1-4,7 got {text!r}")
        ids.extend(range(int(first), int(last or first) + 1))
    return ids


def _squares(text: str) -> tuple[int, int]:
    x, _, y = text.partition("x")
    if not (x.isdigit() and y.isdigit()):
        raise argparse.ArgumentTypeError(f"expected COLUMNSxROWS like 7x5, got {text!r}")
    return int(x), int(y)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tracker-calibrate",
        description="Print markers, calibrate the ceiling camera's intrinsics and its floor, check a calibration.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    m = sub.add_parser("markers", help="printable marker sheets (PNG + PDF at true size) or a ChArUco board")
    m.add_argument("--kind", default="robot", choices=("robot", "obstacle", "reference"), help="label on the sheet")
    m.add_argument("--ids", type=_ids, default=[0, 1, 2, 3], help="marker ids, e.g. 1-4,10 (default 0-3)")
    m.add_argument("--size", type=float, default=0.07, help="side of the black square, metres (default 0.07)")
    m.add_argument("--dictionary", default=DEFAULT_DICTIONARY, choices=DICTIONARY_NAMES)
    m.add_argument("--charuco", action="store_true", help="a ChArUco calibration board instead")
    m.add_argument("--squares", type=_squares, default=(7, 5), help="ChArUco squares COLUMNSxROWS (default 7x5)")
    m.add_argument("--square", type=float, default=0.04, help="ChArUco square side, metres (default 0.04)")
    m.add_argument("--marker", type=float, default=0.03, help="ChArUco marker side, metres (default 0.03)")
    m.add_argument("--board-dictionary", default="DICT_5X5_100", choices=DICTIONARY_NAMES)
    m.add_argument("--dpi", type=int, default=300)
    m.add_argument("--output", required=True, help="folder for the sheets")

    i = sub.add_parser("intrinsics", help="intrinsics from ChArUco images, written as ROS camera_info YAML")
    source = i.add_mutually_exclusive_group(required=True)
    source.add_argument("--images", help="folder of ChArUco board images")
    source.add_argument("--camera", type=int, metavar="INDEX", help="live camera: grab --frames views")
    i.add_argument("--frames", type=int, default=25, help="views to grab from a live camera")
    i.add_argument("--squares", type=_squares, default=(7, 5))
    i.add_argument("--square", type=float, default=0.04)
    i.add_argument("--marker", type=float, default=0.03)
    i.add_argument("--board-dictionary", default="DICT_5X5_100", choices=DICTIONARY_NAMES)
    i.add_argument("--min-views", type=int, default=10)
    i.add_argument("--max-rms", type=float, default=1.0, help="px")
    i.add_argument("--output", required=True, help="camera_info YAML to write")

    f = sub.add_parser("floor", help="camera pose from floor reference markers at surveyed positions")
    f.add_argument("--image", required=True, help="one frame showing at least four reference markers")
    f.add_argument("--intrinsics", required=True, help="camera_info YAML")
    f.add_argument("--reference", required=True, help="YAML: dictionary, marker_size, markers: {id: [x, y]}")
    f.add_argument("--max-residual", type=float, default=10.0, help="largest accepted residual, mm (default 10)")
    f.add_argument("--output", required=True, help="calibration file to write")

    c = sub.add_parser("check", help="annotated image and poses of every marker seen")
    c.add_argument("--image", required=True)
    c.add_argument("--calibration", required=True)
    heights = c.add_mutually_exclusive_group()
    heights.add_argument("--config", help="formation-bridge configuration (marker ids, sizes, heights)")
    heights.add_argument("--height", type=float, help="put every non-reference marker at this height, metres")
    c.add_argument("--output", help="annotated PNG to write")
    c.add_argument("--json", action="store_true", help="print one JSON object per marker: id, kind, x, y, theta")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return {"markers": _markers, "intrinsics": _intrinsics, "floor": _floor, "check": _check}[args.command](args)
    except TrackerError as error:
        print(f"tracker-calibrate {args.command}: {error}", file=sys.stderr)
        return 2


def _read_grey(path: str) -> np.ndarray:
    image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise TrackerError(f"{path}: not a readable image")
    return image


def _markers(args: argparse.Namespace) -> int:
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    if args.charuco:
        board = Board(args.squares, args.square, args.marker, args.board_dictionary).opencv()
        per_metre = args.dpi / 0.0254
        size = (round(args.squares[0] * args.square * per_metre), round(args.squares[1] * args.square * per_metre))
        page = board.generateImage(size, marginSize=0)
        margin = round(0.01 * per_metre)
        page = cv2.copyMakeBorder(page, margin, margin * 3, margin, margin, cv2.BORDER_CONSTANT, value=255)
        label = (
            f"ChArUco {args.squares[0]}x{args.squares[1]}, square {args.square * 1000:.0f} mm, marker "
            f"{args.marker * 1000:.0f} mm, {args.board_dictionary} - print at 100 %, glue flat"
        )
        cv2.putText(
            page,
            label,
            (margin, page.shape[0] - margin),
            cv2.FONT_HERSHEY_SIMPLEX,
            per_metre * 0.0001,
            0,
            2,
            cv2.LINE_AA,
        )
        written = save_page(page, str(out / "charuco"), args.dpi)
    else:
        page = marker_sheet(args.dictionary, args.ids, args.size, args.kind, args.dpi)
        written = save_page(page, str(out / f"{args.kind}_markers"), args.dpi)
    print("\n".join(written))
    return 0


def _intrinsics(args: argparse.Namespace) -> int:
    if args.images:
        folder = Path(args.images)
        if not folder.is_dir():
            raise TrackerError(f"{folder}: not a folder of images")
        images = [_read_grey(str(p)) for p in sorted(folder.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES]
    else:
        capture = cv2.VideoCapture(args.camera)
        if not capture.isOpened():
            raise TrackerError(f"cannot open camera {args.camera}")
        images = []
        while len(images) < args.frames:
            ok, frame = capture.read()
            if not ok:
                raise TrackerError(f"camera {args.camera} stopped delivering frames")
            images.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
        capture.release()
    board = Board(args.squares, args.square, args.marker, args.board_dictionary)
    result: IntrinsicsResult = calibrate_intrinsics(images, board, min_views=args.min_views, max_rms=args.max_rms)
    result.intrinsics.save(args.output)
    k = result.intrinsics.camera_matrix
    print(
        f"{args.output}: {result.views} views, RMS reprojection error {result.rms:.3f} px, "
        f"fx {k[0, 0]:.1f} fy {k[1, 1]:.1f} cx {k[0, 2]:.1f} cy {k[1, 2]:.1f}, "
        f"distortion {np.round(result.intrinsics.distortion, 4).tolist()}"
    )
    return 0


def _floor(args: argparse.Namespace) -> int:
    image = _read_grey(args.image)
    intrinsics = Intrinsics.load(args.intrinsics)
    if (image.shape[1], image.shape[0]) != (intrinsics.width, intrinsics.height):
        raise TrackerError(
            f"{args.image} is {image.shape[1]}x{image.shape[0]} but {args.intrinsics} was calibrated "
            f"at {intrinsics.width}x{intrinsics.height}"
        )
    calibration = calibrate_floor(
        image, intrinsics, References.load(args.reference), max_residual=args.max_residual / 1000
    )
    calibration.save(args.output)
    centre = calibration.camera.centre
    print(f"{args.output}: camera at x {centre[0]:.3f} y {centre[1]:.3f} z {centre[2]:.3f} m")
    for marker_id, residual in sorted(calibration.residuals.items()):
        print(f"  reference {marker_id}: residual {residual * 1000:.2f} mm")
    return 0


def _check(args: argparse.Namespace) -> int:
    image = _read_grey(args.image)
    calibration = Calibration.load(args.calibration)
    specs: dict[int, MarkerSpec] = calibration.reference_specs()
    dictionary, size = calibration.dictionary, calibration.marker_size
    if args.config:
        platform, dictionary, size = platform_markers(_read_yaml(args.config), args.config)
        specs.update(platform)
    detector = MarkerDetector(dictionary)
    detections = detector.detect(image)
    if args.height is not None or not args.config:
        height = 0.0 if args.height is None else args.height
        for d in detections:
            specs.setdefault(d.marker_id, MarkerSpec(d.marker_id, "marker", size, height))
    pipeline = MarkerTracker(calibration.camera, specs, detector, Tracker())
    poses = pipeline.poses(detections)
    annotated = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    cv2.aruco.drawDetectedMarkers(
        annotated,
        [d.corners.reshape(1, 4, 2).astype(np.float32) for d in detections],
        np.array([[d.marker_id] for d in detections]) if detections else None,
    )
    _draw_floor_axes(annotated, calibration)
    for marker_id, found in sorted(poses.items()):
        spec = specs[marker_id]
        for x, y, theta in found:
            if args.json:
                print(
                    json.dumps(
                        {
                            "id": marker_id,
                            "kind": spec.kind,
                            "x": round(x, 5),
                            "y": round(y, 5),
                            "theta": round(theta, 5),
                        }
                    )
                )
            tip = calibration.camera.project(
                np.array([[x, y, spec.height], [x + 0.1 * math.cos(theta), y + 0.1 * math.sin(theta), spec.height]])
            )
            cv2.arrowedLine(
                annotated,
                tuple(np.round(tip[0]).astype(int)),
                tuple(np.round(tip[1]).astype(int)),
                (0, 200, 255),
                2,
                cv2.LINE_AA,
            )
            cv2.putText(
                annotated,
                f"{marker_id} {spec.kind} ({x:.3f}, {y:.3f}) {math.degrees(theta):.1f} deg",
                tuple(np.round(tip[0] + [8, -8]).astype(int)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (0, 255, 0),
                1,
                cv2.LINE_AA,
            )
    if args.output:
        cv2.imwrite(args.output, annotated)
    if not args.json:
        print(
            f"{len(detections)} marker(s) seen, {sum(len(v) for v in poses.values())} located"
            + (f"; annotated image: {args.output}" if args.output else "")
        )
    return 0


def _draw_floor_axes(image: np.ndarray, calibration: Calibration) -> None:
    points = calibration.camera.project(np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0]], dtype=np.float64))
    origin = tuple(np.round(points[0]).astype(int))
    for tip, colour, name in ((points[1], (0, 0, 255), "x"), (points[2], (0, 255, 0), "y")):
        cv2.arrowedLine(image, origin, tuple(np.round(tip).astype(int)), colour, 2, cv2.LINE_AA)
        cv2.putText(image, name, tuple(np.round(tip).astype(int)), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, 2)


if __name__ == "__main__":
    raise SystemExit(main())
