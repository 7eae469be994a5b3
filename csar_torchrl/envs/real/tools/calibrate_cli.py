"""``csar-calibrate``: the camera-to-robot calibration procedures
(:mod:`~csar_torchrl.envs.real.tools.calibrate`) from the command line, writing the calibration
file (:class:`~csar_torchrl.envs.real.calibration.CameraCalibration`)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.se3 import pose_to_matrix
from csar_torchrl.envs.real.tools.calibrate import (
    BoardSpec,
    calibrate_from_board,
    calibrate_hand_eye,
    synthetic_hand_eye_check,
    transform_error,
)

__all__ = ["build_parser", "main"]


def _camera_from_args(args):
    from csar_torchrl.envs.real.drivers import cameras

    if args.camera == "kinect":
        return cameras.AzureKinectCamera()
    if args.camera == "realsense":
        return cameras.RealSenseCamera()
    if args.camera == "replay":
        if not args.replay_dir:
            raise SystemExit("--camera replay needs --replay-dir DIR (frames from record_frames).")
        return cameras.ReplayCamera(args.replay_dir)
    raise SystemExit(f"unknown camera {args.camera!r}")


def _board_from_args(args) -> BoardSpec:
    return BoardSpec(args.cols, args.rows, args.marker_length, args.marker_separation,
                     args.dictionary)


def _cmd_board_image(args) -> int:
    spec = _board_from_args(args)
    img = spec.image(px_per_m=args.px_per_mm * 1000.0)
    cv2.imwrite(str(args.output), img)
    w, h = spec.size
    print(f"wrote {args.output}: {spec.cols}x{spec.rows} {spec.dictionary} markers, "
          f"{w * 1000:.0f} x {h * 1000:.0f} mm; print at {args.px_per_mm} px/mm and check the "
          f"marker side measures {spec.marker_length * 1000:.1f} mm.")
    return 0


def _cmd_board(args) -> int:
    spec = _board_from_args(args)
    cam = _camera_from_args(args)
    try:
        frame = cam.capture()
    finally:
        cam.close()
    calib = calibrate_from_board(frame.color, frame.intrinsics, frame.distortion,
                                 pose_to_matrix(args.board_pose), spec)
    calib.save(args.output)
    print(f"saved {args.output}: camera at {np.round(calib.T_base_camera[:3, 3], 4).tolist()} "
          f"(reprojection {calib.reprojection_error_px:.3f} px, {calib.meta['markers']} markers)")
    return 0


def _cmd_hand_eye(args) -> int:
    from csar_torchrl.envs.real.drivers.ur_arm import URRTDEArm
    from csar_torchrl.envs.real.safety import SafetyLayer, SafetyLimits

    spec = _board_from_args(args)
    poses = json.loads(Path(args.poses).read_text())
    if not isinstance(poses, list) or len(poses) < 3:
        raise SystemExit("--poses must be a JSON list of >= 3 TCP poses [x, y, z, rx, ry, rz].")
    # calibration poses tilt the tool: only the orientation limit is relaxed
    limits = SafetyLimits(orientation_tolerance=math.radians(args.max_tilt_deg))
    arm = SafetyLayer(URRTDEArm(args.robot_ip), limits=limits, dry_run=args.dry_run)
    cam = _camera_from_args(args)
    T_list, images = [], []
    try:
        for pose in poses:
            arm.move_linear(pose, speed=0.1, acceleration=0.3)
            time.sleep(args.settle)
            frame = cam.capture()
            T_list.append(pose_to_matrix(arm.get_tcp_pose()))
            images.append(frame.color)
    finally:
        cam.close()
        arm.close()
    if args.dry_run:
        print(f"dry run: {len(arm.command_log)} moves checked and logged, nothing sent.")
        return 0
    calib = calibrate_hand_eye(T_list, images, frame.intrinsics, frame.distortion, spec)
    calib.save(args.output)
    print(f"saved {args.output} from {calib.meta['views']} views "
          f"(mean reprojection {calib.reprojection_error_px:.3f} px)")
    return 0


def _cmd_synthetic(args) -> int:
    calib, T_true = synthetic_hand_eye_check(seed=args.seed, n_views=args.views)
    dt, dr = transform_error(calib.T_base_camera, T_true)
    print(f"synthetic hand-eye: {calib.meta['views']} views, error {dt * 1000:.3f} mm, "
          f"{dr:.4f} deg")
    if args.output:
        calib.save(args.output)
        print(f"saved {args.output}")
    return 0 if (dt < 0.002 and dr < 0.5) else 1


def _cmd_show(args) -> int:
    calib = CameraCalibration.load(args.file)
    print(json.dumps(calib.to_dict(), indent=2))
    return 0


def _bounded_float(name: str, lo: float, hi: float, *, lo_open: bool = False):
    """An argparse ``type``: a finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``);
    NaN, inf and anything outside are rejected with a message naming the option."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        above = v > lo if lo_open else v >= lo
        if not (above and v <= hi):  # NaN fails both comparisons
            bracket = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(
                f"{name} must be a finite number in {bracket}{lo:g}, {hi:g}], got {text!r}"
            )
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="csar-calibrate",
        description="Camera-to-robot calibration for RealUR5Env with ArUco markers (OpenCV).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def board_args(p):
        p.add_argument("--cols", type=int, default=5)
        p.add_argument("--rows", type=int, default=4)
        p.add_argument("--marker-length", type=float, default=0.04, help="metres")
        p.add_argument("--marker-separation", type=float, default=0.01, help="metres")
        p.add_argument("--dictionary", default="DICT_4X4_50")

    def camera_args(p):
        p.add_argument("--camera", choices=["kinect", "realsense", "replay"], default="kinect")
        p.add_argument("--replay-dir", default=None)

    p = sub.add_parser("board-image", help="write a printable ArUco board image")
    board_args(p)
    p.add_argument("--px-per-mm", type=float, default=10.0)
    p.add_argument("--output", type=Path, default=Path("aruco_board.png"))
    p.set_defaults(fn=_cmd_board_image)

    p = sub.add_parser("board", help="extrinsic from a board lying at a known pose")
    board_args(p)
    camera_args(p)
    p.add_argument("--board-pose", type=_bounded_float("--board-pose", -10.0, 10.0), nargs=6,
                   required=True,
                   metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
                   help="board frame in the robot base frame (UR pose)")
    p.add_argument("--output", type=Path, default=Path("camera_calibration.json"))
    p.set_defaults(fn=_cmd_board)

    p = sub.add_parser("hand-eye", help="eye-to-hand with a board on the tool (moves the robot)")
    board_args(p)
    camera_args(p)
    p.add_argument("--robot-ip", required=True)
    p.add_argument("--poses", required=True, help="JSON list of TCP poses to visit")
    p.add_argument("--max-tilt-deg", type=_bounded_float("--max-tilt-deg", 0.0, 90.0,
                                                         lo_open=True), default=40.0,
                   help="largest tool tilt from top-down the safety layer allows (0, 90]")
    p.add_argument("--settle", type=_bounded_float("--settle", 0.0, 60.0), default=0.5,
                   help="seconds before each capture")
    p.add_argument("--dry-run", action="store_true", help="check and log moves, send nothing")
    p.add_argument("--output", type=Path, default=Path("camera_calibration.json"))
    p.set_defaults(fn=_cmd_hand_eye)

    p = sub.add_parser("synthetic", help="self-check on rendered views of a known set-up")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", type=int, default=12)
    p.add_argument("--output", type=Path, default=None)
    p.set_defaults(fn=_cmd_synthetic)

    p = sub.add_parser("show", help="print a calibration file")
    p.add_argument("file", type=Path)
    p.set_defaults(fn=_cmd_show)
    return parser


def main(argv=None) -> int:
    """Entry point of ``csar-calibrate``."""
    args = build_parser().parse_args(argv)
    return int(args.fn(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
