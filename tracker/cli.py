"""``tracker-calibrate``: print markers, calibrate intrinsics and the floor, check a calibration.

tracker-calibrate markers --kind robot --ids 1-4 --size 0.07 --output sheets/
tracker-calibrate markers --kind reference --ids 40-43 --size 0.10 --output sheets/   (4 pages)
tracker-calibrate markers --charuco --output sheets/   (7x5 squares of 36 mm on A4)
tracker-calibrate intrinsics --images calib_images/ --output camera.yaml
tracker-calibrate floor --image FRAME --intrinsics camera.yaml --reference refs.yaml --output calib.yaml
tracker-calibrate check --image FRAME --calibration calib.yaml [--config lab.yaml | --height 0.07] [--json]
tracker-calibrate rehearse --output DIR   (practice images, refs.yaml, lab.yaml and truth.yaml)

``intrinsics``, ``floor`` and ``check`` take ``--truth DIR/truth.yaml`` after a rehearsal and print
their errors against the true values.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any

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
from .markers import (
    DEFAULT_DICTIONARY,
    DICTIONARY_NAMES,
    MARKER_HEIGHTS,
    MARKER_SIDES,
    PAGE_SIZES,
    MarkerSpec,
    SheetLayout,
    charuco_sheet,
    in_metres,
    render_sheet,
    save_pages,
    sheet_layout,
)
from .pipeline import MarkerTracker
from .sources import IMAGE_SUFFIXES
from .tracks import Tracker
from .truth import Truth, intrinsics_report, load_truth, marker_error


def _ids(text: str) -> list[int]:
    ids: list[int] = []
    for part in text.split(","):
        first, _, last = part.partition("-")
        if not first.isdigit() or (last and not last.isdigit()):
            raise argparse.ArgumentTypeError(f"expected ids like 1-4,7 got {text!r}")
        if int(last or first) < int(first):
            raise argparse.ArgumentTypeError(f"{part} is an empty range: write the smaller id first ({last}-{first})")
        ids.extend(range(int(first), int(last or first) + 1))
    return ids


def _squares(text: str) -> tuple[int, int]:
    x, _, y = text.partition("x")
    if not (x.isdigit() and y.isdigit()):
        raise argparse.ArgumentTypeError(f"expected COLUMNSxROWS like 7x5, got {text!r}")
    return int(x), int(y)


BOARD_SQUARES = (7, 5)
BOARD_SQUARE = 0.036
"""m: default ChArUco square; 7x5 squares of 36 mm (252 x 180 mm) fit an A4 page."""
BOARD_MARKER = 0.027
"""m: default ChArUco marker side (3/4 of the square)."""


def _board_arguments(parser: argparse.ArgumentParser) -> None:
    """The ChArUco board options, the same for printing it (markers) and for calibrating (intrinsics)."""
    parser.add_argument(
        "--squares", type=_squares, default=BOARD_SQUARES, help="ChArUco squares COLUMNSxROWS (default 7x5)"
    )
    parser.add_argument(
        "--square", type=float, default=BOARD_SQUARE, help=f"ChArUco square side, metres (default {BOARD_SQUARE})"
    )
    parser.add_argument(
        "--marker", type=float, default=BOARD_MARKER, help=f"ChArUco marker side, metres (default {BOARD_MARKER})"
    )
    parser.add_argument("--board-dictionary", default="DICT_5X5_100", choices=DICTIONARY_NAMES)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tracker-calibrate",
        description="Print markers, calibrate the ceiling camera's intrinsics and its floor, check a calibration.",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    m = sub.add_parser(
        "markers",
        help="printable marker sheets or a ChArUco board (PNG + PDF at true size)",
        description="Printable marker sheets, as many pages as the markers need, or a ChArUco board. "
        "Files are named after the kind, the ids, the size and the page number; an existing file is "
        "never replaced without --force.",
    )
    m.add_argument("--kind", default="robot", choices=("robot", "obstacle", "reference"), help="label on the sheet")
    m.add_argument("--ids", type=_ids, default=[0, 1, 2, 3], help="marker ids, e.g. 1-4,10 (default 0-3)")
    m.add_argument("--size", type=float, default=0.07, help="side of the black square, metres (default 0.07)")
    m.add_argument("--dictionary", default=DEFAULT_DICTIONARY, choices=DICTIONARY_NAMES)
    m.add_argument("--page", default="A4", choices=tuple(PAGE_SIZES), help="paper size (default A4)")
    m.add_argument("--per-id", action="store_true", help="one file (one page) per marker id")
    m.add_argument("--force", action="store_true", help="replace sheets that already exist in --output")
    m.add_argument("--charuco", action="store_true", help="a ChArUco calibration board instead")
    _board_arguments(m)
    m.add_argument("--dpi", type=int, default=300)
    m.add_argument("--output", required=True, help="folder for the sheets")

    i = sub.add_parser("intrinsics", help="intrinsics from ChArUco images, written as ROS camera_info YAML")
    source = i.add_mutually_exclusive_group(required=True)
    source.add_argument("--images", help="folder of ChArUco board images")
    source.add_argument("--camera", type=int, metavar="INDEX", help="live camera: grab --frames views")
    i.add_argument("--frames", type=int, default=25, help="views to grab from a live camera")
    _board_arguments(i)
    i.add_argument("--min-views", type=int, default=10)
    i.add_argument("--max-rms", type=float, default=1.0, help="px")
    i.add_argument("--output", required=True, help="camera_info YAML to write")
    i.add_argument("--force", action="store_true", help="replace an existing --output file")

    f = sub.add_parser("floor", help="camera pose from floor reference markers at surveyed positions")
    f.add_argument("--image", required=True, help="one frame showing at least four reference markers")
    f.add_argument("--intrinsics", required=True, help="camera_info YAML")
    f.add_argument("--reference", required=True, help="YAML: dictionary, marker_size, markers: {id: [x, y]}")
    f.add_argument("--max-residual", type=float, default=10.0, help="largest accepted residual, mm (default 10)")
    f.add_argument("--output", required=True, help="calibration file to write")
    f.add_argument("--force", action="store_true", help="replace an existing --output file")

    c = sub.add_parser("check", help="annotated image and poses of every marker seen")
    c.add_argument("--image", required=True)
    c.add_argument("--calibration", required=True)
    heights = c.add_mutually_exclusive_group()
    heights.add_argument("--config", help="formation-bridge configuration (marker ids, sizes, heights)")
    heights.add_argument("--height", type=float, help="put every non-reference marker at this height, metres")
    c.add_argument("--output", help="annotated PNG to write")
    c.add_argument("--json", action="store_true", help="print one JSON object per marker: id, kind, x, y, theta")

    r = sub.add_parser(
        "rehearse",
        help="render a practice calibration (ChArUco views, a ceiling frame, refs.yaml, lab.yaml, truth.yaml)",
        description="Render everything needed to practise intrinsics, floor and check without a camera, "
        "with the true values in truth.yaml; give --truth DIR/truth.yaml to those commands to read their errors.",
    )
    r.add_argument("--output", required=True, help="folder to write (created)")
    r.add_argument("--views", type=int, default=15, help="ChArUco views to render (default 15)")
    r.add_argument("--seed", type=int, default=0, help="seed of the board poses, the scene and the noise")
    r.add_argument("--force", action="store_true", help="replace a rehearsal already in --output")
    for command in (i, f, c):
        command.add_argument("--truth", help="truth.yaml of a rehearsal: print the errors against it")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        # a wrong truth file is refused before any work is done
        args.truth = load_truth(args.truth) if getattr(args, "truth", None) else None
        commands = {"markers": _markers, "intrinsics": _intrinsics, "floor": _floor, "check": _check}
        return {**commands, "rehearse": _rehearse}[args.command](args)
    except TrackerError as error:
        print(f"tracker-calibrate {args.command}: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # intrinsics, floor and check write their file once their work is done: nothing is half-written
        print(f"tracker-calibrate {args.command}: interrupted (SIGINT); nothing more written", file=sys.stderr)
        return 128 + signal.SIGINT
    except BrokenPipeError:
        # the reader of stdout went away (``check --json | head``): what it read is all it wanted;
        # stdout goes to /dev/null so that Python's flush at exit does not raise again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE


def _read_grey(path: str) -> np.ndarray:
    if not Path(path).is_file():
        raise TrackerError(f"{path}: no such image file")
    image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise TrackerError(f"{path}: not a readable image")
    return image


def _id_ranges(ids: list[int]) -> str:
    """``[1, 2, 3, 4, 10]`` as ``1-4_10``, for file names."""
    parts: list[str] = []
    ordered = sorted(ids)
    start = previous = ordered[0]
    for marker_id in [*ordered[1:], None]:
        if marker_id is not None and marker_id == previous + 1:
            previous = marker_id
            continue
        parts.append(str(start) if start == previous else f"{start}-{previous}")
        if marker_id is not None:
            start = previous = marker_id
    return "_".join(parts)


def _sheet_files(out: Path, layout: SheetLayout, per_id: bool) -> list[tuple[list[int], list[Path], Path]]:
    """For each file group: the page indices, their PNG paths and the PDF path."""
    size = f"{layout.size * 1000:.0f}mm"
    if per_id:
        stems = [f"{layout.kind}_{page[0].marker_id}_{size}" for page in layout.pages]
        return [([k], [out / f"{stem}.png"], out / f"{stem}.pdf") for k, stem in enumerate(stems)]
    stem = f"{layout.kind}_{_id_ranges([p.marker_id for page in layout.pages for p in page])}_{size}"
    count = len(layout.pages)
    pngs = [out / (f"{stem}.png" if count == 1 else f"{stem}_p{k + 1}of{count}.png") for k in range(count)]
    return [(list(range(count)), pngs, out / f"{stem}.pdf")]


def _refuse_overwrite(paths: list[Path], force: bool) -> None:
    existing = [p for p in paths if p.exists()]
    if existing and not force:
        more = f" (and {len(existing) - 1} more)" if len(existing) > 1 else ""
        raise TrackerError(
            f"{existing[0]} already exists{more}; nothing written: choose another --output or pass --force to replace"
        )


def _board_sizes(args: argparse.Namespace) -> None:
    """The ChArUco square and marker sides in metres, the marker smaller than its square."""
    in_metres(args.square, "--square", MARKER_SIDES)
    in_metres(args.marker, "--marker", MARKER_SIDES)
    if args.marker >= args.square:
        raise TrackerError(f"--marker {args.marker:g} m must be smaller than --square {args.square:g} m")


def _markers(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if args.charuco:
        _board_sizes(args)
        board = Board(args.squares, args.square, args.marker, args.board_dictionary).opencv()
        label = (
            f"ChArUco {args.squares[0]}x{args.squares[1]}, square {args.square * 1000:.0f} mm, marker "
            f"{args.marker * 1000:.0f} mm, {args.board_dictionary}"
        )
        page, _ = charuco_sheet(board, label, dpi=args.dpi, page=args.page)
        stem = f"charuco_{args.squares[0]}x{args.squares[1]}_{args.square * 1000:.0f}mm_{args.page}"
        groups = [([0], [out / f"{stem}.png"], out / f"{stem}.pdf")]
        pages = [page]
    else:
        in_metres(args.size, "--size", MARKER_SIDES)
        layout = sheet_layout(
            args.dictionary, args.ids, args.size, args.kind, dpi=args.dpi, page=args.page, per_id=args.per_id
        )
        groups = _sheet_files(out, layout, args.per_id)
        pages = render_sheet(layout)
    _refuse_overwrite([path for _, pngs, pdf in groups for path in (*pngs, pdf)], args.force)
    out.mkdir(parents=True, exist_ok=True)
    written: list[str] = []
    for indices, pngs, pdf in groups:
        written += save_pages([pages[k] for k in indices], [str(p) for p in pngs], str(pdf), args.dpi)
    print("\n".join(written))
    return 0


def _intrinsics(args: argparse.Namespace) -> int:
    _board_sizes(args)
    _refuse_overwrite([Path(args.output)], args.force)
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
    if args.truth:
        print(f"  {intrinsics_report(result.intrinsics, args.truth.intrinsics)}")
    return 0


def _floor(args: argparse.Namespace) -> int:
    _refuse_overwrite([Path(args.output)], args.force)
    image = _read_grey(args.image)
    if not Path(args.intrinsics).exists():
        raise TrackerError(
            f"--intrinsics {args.intrinsics}: no such file; make it first with 'tracker-calibrate intrinsics "
            f"--images VIEWS/ --output {args.intrinsics}'"
        )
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
    for marker_id in sorted(set(calibration.references) - set(calibration.residuals)):
        print(f"  reference {marker_id}: not seen in {args.image}, not used")
    if args.truth:
        error = centre - args.truth.centre
        print(
            f"  against truth: camera centre off by {np.linalg.norm(error) * 1000:.1f} mm "
            f"(x {error[0] * 1000:+.1f}, y {error[1] * 1000:+.1f}, z {error[2] * 1000:+.1f} mm)"
        )
    return 0


def _check(args: argparse.Namespace) -> int:
    if args.height is not None:
        in_metres(args.height, "--height", MARKER_HEIGHTS)
    if args.output and not cv2.haveImageWriter(args.output):
        raise TrackerError(f"--output {args.output}: expected an image file name ending in .png or .jpg")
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
    truth: Truth | None = args.truth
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
            seen = {"id": marker_id, "kind": spec.kind, "x": round(x, 5), "y": round(y, 5), "theta": round(theta, 5)}
            seen.update(_truth_errors(truth, marker_id, x, y, theta))
            if args.json:
                print(json.dumps(seen))
            elif truth is not None:
                print(_truth_line(seen))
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
    if args.output and not cv2.imwrite(args.output, annotated):
        raise TrackerError(f"--output {args.output}: could not write the annotated image there")
    if not args.json:
        print(
            f"{len(detections)} marker(s) seen, {sum(len(v) for v in poses.values())} located"
            + (f"; annotated image: {args.output}" if args.output else "")
        )
    return 0


def _truth_errors(truth: Truth | None, marker_id: int, x: float, y: float, theta: float) -> dict[str, Any]:
    """The position (m) and heading (rad) errors of one located marker against a rehearsal's truth."""
    if truth is None:
        return {}
    if marker_id not in truth.markers:
        return {"error": "not in the truth file"}
    position, heading = marker_error(truth.markers[marker_id], x, y, theta)
    return {"position_error": round(position, 6), "heading_error": None if heading is None else round(heading, 6)}


def _truth_line(seen: dict[str, Any]) -> str:
    """``  robot 1: 0.4 mm, 0.1 deg from truth`` for the text output of check --truth."""
    if "position_error" not in seen:
        return f"  {seen['kind']} {seen['id']}: {seen.get('error')}"
    heading = seen["heading_error"]
    turn = "" if heading is None else f", {math.degrees(heading):.2f} deg"
    return f"  {seen['kind']} {seen['id']}: {seen['position_error'] * 1000:.2f} mm{turn} from truth"


def _rehearse(args: argparse.Namespace) -> int:
    # the one place tracker reaches into sim: the rehearsal renders with the emulator's camera, and
    # only this command needs it (the tracker library never imports sim)
    from sim.calibration import RehearsalScene, write_rehearsal

    out = Path(args.output)
    if args.views < 1:
        raise TrackerError(f"--views: expected at least 1 view, got {args.views}")
    _refuse_overwrite([out / "truth.yaml", out / "charuco"], args.force)
    # rendered beside it, then moved in whole: a Ctrl-C midway left a charuco/ that the next attempt refused
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        files = write_rehearsal(staging, RehearsalScene(views=args.views, seed=args.seed))
        out.mkdir(exist_ok=True)
        for entry in staging.iterdir():
            if (out / entry.name).is_dir():  # a rehearsal replaced (--force)
                shutil.rmtree(out / entry.name)
            os.replace(entry, out / entry.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    print(f"{out}: {args.views} ChArUco views in {out / 'charuco'}, {', '.join(p.name for p in files[args.views :])}")
    print("practise, in order (each prints its errors against truth.yaml):")
    truth = out / "truth.yaml"
    steps = (
        f"intrinsics --images {out / 'charuco'} --output {out / 'camera.yaml'}",
        f"floor --image {out / 'ceiling.png'} --intrinsics {out / 'camera.yaml'} --reference {out / 'refs.yaml'} "
        f"--output {out / 'calib.yaml'}",
        f"check --image {out / 'ceiling.png'} --calibration {out / 'calib.yaml'} --config {out / 'lab.yaml'} "
        f"--output {out / 'annotated.png'}",
    )
    for step in steps:
        print(f"  tracker-calibrate {step} --truth {truth}")
    return 0


def _draw_floor_axes(image: np.ndarray, calibration: Calibration) -> None:
    points = calibration.camera.project(np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0]], dtype=np.float64))
    origin = tuple(np.round(points[0]).astype(int))
    for tip, colour, name in ((points[1], (0, 0, 255), "x"), (points[2], (0, 255, 0), "y")):
        cv2.arrowedLine(image, origin, tuple(np.round(tip).astype(int)), colour, 2, cv2.LINE_AA)
        cv2.putText(image, name, tuple(np.round(tip).astype(int)), cv2.FONT_HERSHEY_SIMPLEX, 0.6, colour, 2)


if __name__ == "__main__":
    raise SystemExit(main())
