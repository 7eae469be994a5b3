"""csar-bringup against a loopback cell: the ur_rtde arm driver over the fake RTDE controller with
ur_rtde's real DashboardClient and a fake Dashboard Server, the EPick URCap loopback server, a
synthetic camera with an exact calibration; and against the simulated-hardware driver set."""

from __future__ import annotations

import numpy as np
import pytest

from csar_torchrl.envs.heightmap import Workspace
from csar_torchrl.envs.real.calibration import CameraCalibration
from csar_torchrl.envs.real.drivers.cameras import StaticCamera
from csar_torchrl.envs.real.drivers.epick import EPickSocketGripper
from csar_torchrl.envs.real.interfaces import RGBDFrame
from csar_torchrl.envs.real.tools.bringup import STEPS, run_checklist
from csar_torchrl.envs.real.tools.bringup_cli import main
from tests.envs.real.drivers.epick_server import EPickLoopbackServer
from tests.envs.real.drivers.test_ur_arm import FakeCell

TCP = [0.0, 0.0, 0.15, 0.0, 0.0, 0.0]
ENV = dict(workspace_center=(0.5, 0.0), heightmap_size=64, heightmap_resolution=0.007)


@pytest.fixture
def cell():
    c = FakeCell()
    yield c
    c.close()


@pytest.fixture
def epick():
    with EPickLoopbackServer(object_present=False) as server:
        yield server


def _calibration(cam: StaticCamera, rms=0.25) -> CameraCalibration:
    return CameraCalibration(cam.T_base_camera, cam.intrinsics, cam.distortion, "board", rms)


def _run(cell, epick, *, camera=None, calibration=None, lines=None, **kw):
    arm = cell.arm(tcp_offset=TCP)
    camera = camera or StaticCamera()
    args = dict(arm=arm, gripper=lambda: EPickSocketGripper("127.0.0.1", port=epick.port),
                camera=camera, calibration=calibration or _calibration(camera),
                tcp_offset=TCP, payload_mass=1.2, expect_object=False, grip_timeout=0.3,
                home_pose=[0.5, 0.0, 0.40, np.pi, 0.0, 0.0], num_objects=1, env_kwargs=ENV,
                dry_run_steps=2, log=(lines.append if lines is not None else None))
    args.update(kw)
    try:
        return run_checklist(**args)
    finally:
        arm.close()


def test_every_check_passes_on_a_healthy_loopback_cell(cell, epick):
    lines = []
    results = _run(cell, epick, lines=lines)
    assert [r.name for r in results] == list(STEPS)
    assert all(r.ok for r in results), "\n".join(lines)
    assert lines[-1] == "all 10 checks passed."
    assert "remote control on" in results[1].detail
    assert not any(e[0] in ("moveL", "moveJ") for e in cell.c.log)  # the dry run sent nothing
    assert "arm commands checked and logged, none sent" in results[-1].detail
    assert "is in remote control" in cell.dashboard_server.commands
    assert any(c.startswith("SET") and "POS 0" in c for c in epick.commands)  # the test grip


def test_stops_at_the_first_failure_with_the_fix(cell, epick):
    cell.c.remote_control = False
    lines = []
    results = _run(cell, epick, lines=lines)
    assert [r.ok for r in results] == [True, False]
    assert results[-1].name == "remote control"
    assert "Local Control" in results[-1].detail and "Remote Control" in results[-1].fix
    assert lines[-2].startswith("[FAIL] remote control") and "fix: switch the pendant" in lines[-2]
    assert lines[-1] == "stopped at the first failure (step 2 of 10)."
    assert epick.commands == []  # the gripper step was never reached


def test_a_tcp_lost_to_a_script_reupload_fails_the_tcp_step(cell, epick):
    arm = cell.arm(tcp_offset=TCP)
    cell.c.tcp = [0.0] * 6  # a re-upload by someone else: the script runs without the TCP
    results = run_checklist(arm=arm, gripper=None, camera=None, calibration=None,
                            tcp_offset=TCP, log=None)
    arm.close()
    assert [r.name for r in results][-1] == "tcp" and not results[-1].ok
    assert "expected [0.0, 0.0, 0.15" in results[-1].detail
    assert "re-upload" in results[-1].fix


def test_payload_mismatch_names_the_option(cell, epick):
    results = _run(cell, epick, payload_mass=2.0)
    assert results[-1].name == "payload" and not results[-1].ok
    assert "--payload-mass" in results[-1].fix


def test_a_gripper_that_cannot_connect_fails_activation_with_the_urcap_fix(cell, epick):
    epick.stop()
    results = _run(cell, epick)
    assert results[-1].name == "gripper activation" and not results[-1].ok
    assert "URCap" in results[-1].detail


class _NoDepthCamera(StaticCamera):
    def capture(self) -> RGBDFrame:
        f = super().capture()
        f.depth[:] = 0.0
        return f


def test_a_camera_without_valid_depth_fails_the_camera_step(cell, epick):
    results = _run(cell, epick, camera=_NoDepthCamera())
    assert results[-1].name == "camera frames" and not results[-1].ok
    assert "0% of the depth pixels" in results[-1].detail and "depth mode" in results[-1].fix


def test_calibration_residual_and_camera_mode_are_checked(cell, epick):
    cam = StaticCamera()
    results = _run(cell, epick, camera=cam, calibration=_calibration(cam, rms=4.0))
    assert results[-1].name == "calibration residual" and not results[-1].ok
    assert "4.00 px" in results[-1].detail and "csar-calibrate" in results[-1].fix
    other = StaticCamera(width=160, height=90)
    results = _run(cell, epick, camera=cam, calibration=_calibration(other))
    assert "made at 160x90" in results[-1].detail


def test_the_simulated_driver_set_passes(tmp_path):
    from csar_torchrl.envs.real.simulated import SimulatedHardware

    ws = Workspace.centered((0.45, 0.0), size=0.448, resolution=0.007)
    hw = SimulatedHardware(ws, camera_resolution=(320, 180), num_objects=3)
    try:
        hw.calibration.reprojection_error_px = 0.3
        path = hw.calibration.save(tmp_path / "cal.json")
        pose0 = hw.arm.get_tcp_pose()
        results = run_checklist(arm=hw.arm, gripper=hw.gripper, camera=hw.camera,
                                calibration=path, home_pose=hw.home_pose,
                                bin_slots=hw.bin_slots(3), num_objects=3, dry_run_steps=2,
                                env_kwargs=dict(heightmap_size=64, heightmap_resolution=0.007),
                                log=None)
        assert all(r.ok for r in results) and len(results) == len(STEPS)
        assert results[1].detail.startswith("n/a")
        assert np.allclose(hw.arm.get_tcp_pose(), pose0)
    finally:
        hw.close()


def test_command_line_reports_the_connect_failure_and_exits_1(capsys, tmp_path):
    # the real ur_rtde against a controller address where nothing listens
    code = main(["--robot-ip", "127.0.0.1", "--calibration", str(tmp_path / "none.json")])
    out = capsys.readouterr().out
    assert code == 1
    assert out.startswith("[FAIL] connect: the arm driver could not be created: ur_rtde ")
    assert "Remote Control mode" in out and "stopped at the first failure (step 1 of 10)" in out


def test_a_stalled_watchdog_kicker_fails_the_watchdog_step(cell, epick):
    arm = cell.arm(tcp_offset=TCP)
    arm._stop_kicker.set()  # the kicker thread ends: the robot would stop at the next check
    arm._kicker.join(1.0)
    results = run_checklist(arm=arm, gripper=None, camera=None, calibration=None,
                            tcp_offset=TCP, payload_mass=1.2, log=None)
    arm.close()
    assert results[-1].name == "watchdog" and not results[-1].ok
    assert "restart the driver" in results[-1].fix
