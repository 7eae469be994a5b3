"""``csar-bringup``: the bring-up checklist (:mod:`~csar_torchrl.envs.real.tools.bringup`) on
the drivers of a robot cell built from the command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from csar_torchrl.envs.real.tools.bringup import STEPS, run_checklist

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="csar-bringup",
        description="Check a real UR5 cell step by step (connect, remote control, TCP, payload, "
                    "watchdog, gripper, test grip, camera, calibration, dry-run episode); stop "
                    "at the first failure and print the fix.")
    p.add_argument("--robot-ip", required=True, help="the UR controller's IP address")
    p.add_argument("--calibration", required=True, type=Path,
                   help="camera_calibration.json made by csar-calibrate")
    p.add_argument("--camera", choices=("kinect", "realsense"), default="kinect")
    p.add_argument("--gripper", choices=("epick-socket", "epick-modbus", "valve"),
                   default="epick-socket")
    p.add_argument("--modbus-port", default="/dev/ttyUSB0")
    p.add_argument("--valve-output", type=int, default=0)
    p.add_argument("--tcp-offset", type=float, nargs=6, default=[0.0, 0.0, 0.15, 0.0, 0.0, 0.0],
                   metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
                   help="the cup tip in the flange frame (metres, rotation vector)")
    p.add_argument("--payload-mass", type=float, default=None, help="kg (EPick + cup + hose)")
    p.add_argument("--payload-cog", type=float, nargs=3, default=[0.0, 0.0, 0.05],
                   metavar=("CX", "CY", "CZ"))
    grip = p.add_mutually_exclusive_group()
    grip.add_argument("--expect-object", dest="expect_object", action="store_true",
                      default=None, help="an object is held against the cup for the test grip")
    grip.add_argument("--no-object", dest="expect_object", action="store_false",
                      help="nothing is under the cup for the test grip")
    p.add_argument("--frames", type=int, default=3)
    p.add_argument("--max-residual-px", type=float, default=1.0)
    p.add_argument("--dry-run-steps", type=int, default=3)
    p.add_argument("--home-pose", type=float, nargs=6, default=None,
                   metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
                   help="where the arm waits while the camera looks (default: its pose now, if "
                        "verified safe)")
    p.add_argument("--bin-slots", type=float, nargs="+", default=None, metavar="XY",
                   help="put-down places outside the workspace: x1 y1 x2 y2 ...")
    p.add_argument("--num-objects", type=int, default=None)
    p.add_argument("--workspace-center", type=float, nargs=2, default=[0.45, 0.0])
    p.add_argument("--heightmap-size", type=int, default=224)
    p.add_argument("--heightmap-resolution", type=float, default=0.002)
    return p


def main(argv=None) -> int:
    """``csar-bringup``: 0 when every check passed, 1 at the first failure."""
    args = build_parser().parse_args(argv)
    from csar_torchrl.envs.real.drivers import cameras, epick
    from csar_torchrl.envs.real.drivers.epick_modbus import EPickModbusGripper
    from csar_torchrl.envs.real.drivers.ur_arm import URRTDEArm
    from csar_torchrl.envs.real.drivers.valve_gripper import ToolDigitalOutputGripper

    payload = None if args.payload_mass is None else (args.payload_mass, args.payload_cog)
    bins = None
    if args.bin_slots is not None:
        if len(args.bin_slots) % 2:
            build_parser().error("--bin-slots takes pairs: x1 y1 x2 y2 ...")
        bins = list(zip(args.bin_slots[0::2], args.bin_slots[1::2], strict=True))
    grippers = {
        "epick-socket": lambda: epick.EPickSocketGripper(args.robot_ip),
        "epick-modbus": lambda: EPickModbusGripper(args.modbus_port),
        "valve": lambda: ToolDigitalOutputGripper(args.robot_ip, output=args.valve_output),
    }
    cams = {"kinect": cameras.AzureKinectCamera, "realsense": cameras.RealSenseCamera}
    results = run_checklist(
        arm=lambda: URRTDEArm(args.robot_ip, tcp_offset=args.tcp_offset, payload=payload),
        gripper=grippers[args.gripper], camera=cams[args.camera],
        calibration=args.calibration, tcp_offset=args.tcp_offset,
        payload_mass=args.payload_mass, expect_object=args.expect_object,
        frames=args.frames, max_residual_px=args.max_residual_px,
        dry_run_steps=args.dry_run_steps, home_pose=args.home_pose, bin_slots=bins,
        num_objects=args.num_objects,
        env_kwargs=dict(workspace_center=tuple(args.workspace_center),
                        heightmap_size=args.heightmap_size,
                        heightmap_resolution=args.heightmap_resolution),
    )
    return 0 if results and all(r.ok for r in results) and len(results) == len(STEPS) else 1


if __name__ == "__main__":
    sys.exit(main())
