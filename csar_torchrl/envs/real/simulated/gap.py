"""The reality gap of the simulated hardware: every number by which the stand-in cell differs
from the sim, and one ``scale`` knob for all of them (:class:`RealityGap`)."""

from __future__ import annotations

import numbers
from dataclasses import dataclass, replace

from csar_torchrl.envs.sim.suction import SealCheck

__all__ = ["RealityGap"]


#: the range of every scalar of :class:`RealityGap`: probabilities and fractions in [0, 1], the
#: magnitudes up to far beyond any camera or calibration (their names say the unit)
_GAP_RANGES = {
    "scale": (0.0, 10.0),
    "depth_noise_base": (0.0, 0.1),
    "depth_noise_quadratic": (0.0, 0.1),
    "depth_quantization": (0.0, 0.05),
    "missing_fraction": (0.0, 1.0),
    "edge_threshold": (0.0, 1.0),
    "extrinsic_translation_error": (0.0, 0.1),
    "extrinsic_rotation_error_deg": (0.0, 10.0),
    "color_gain_std": (0.0, 1.0),
    "color_offset_std": (0.0, 128.0),
    "lighting_gradient": (0.0, 1.0),
    "brightness_jitter": (0.0, 1.0),
    "seal_strictness": (0.0, 1.0),
    "seal_failure_prob": (0.0, 1.0),
    "protective_stop_prob": (0.0, 1.0),
    "cup_compliance": (0.0, 0.1),
}


@dataclass(frozen=True)
class RealityGap:
    """The reality gap of the simulated hardware; magnitudes are multiplied by ``scale``.

    Args:
        scale: one knob for ablations (0 = none, 1 = default).
        distortion: lens ``(k1, k2, p1, p2, k3)`` at scale 1.
        depth_noise_base, depth_noise_quadratic: depth noise sigma ``a + b z^2`` (metres).
        depth_quantization: depth step (metres; Kinect: 1 mm). Not scaled.
        missing_fraction: fraction of depth pixels randomly invalid.
        edge_threshold: depth jump (metres) between neighbours that invalidates a pixel
            (Kinect-like edge / multipath dropout), active when ``scale > 0``.
        extrinsic_translation_error: calibration position error (metres).
        extrinsic_rotation_error_deg: calibration rotation error (degrees). The defaults (2 mm,
            0.25 degree) are the residual of a careful hand-eye calibration of a UR5 with an
            Azure Kinect: flange-based calibration converges to below 0.28 mm and 0.25 degree
            ("On Flange-based 3D Hand-Eye Calibration for Soft Robotic Tactile Welding",
            arXiv:2407.16041, UR5/UR10e with an Azure Kinect DK), and this project's own
            ArUco calibration leaves 0.2-1.2 mm in its tests; 2 mm is a conservative
            checkerboard (Tsai-Lenz) figure. At 0.7 m the rotation moves the heightmap by
            about 3 mm; the earlier default (4 mm, 1 degree) moved it by 7-15 mm.
        color_gain_std, color_offset_std: per-channel colour response.
        lighting_gradient: amplitude of a linear lighting gradient across the image.
        brightness_jitter: per-frame brightness flicker (relative std).
        seal_strictness: 0 = the sim's :class:`SealCheck`, 1 = the strict real seal.
        seal_failure_prob: probability that a good seal still fails (leak, dust).
        protective_stop_prob: probability of a spurious protective stop per descent.
        cup_compliance: how far (metres) the tool may be driven past first contact before the
            robot protective-stops (bellows cup travel). Not scaled.
    """

    scale: float = 1.0
    distortion: tuple[float, float, float, float, float] = (0.12, -0.09, 0.0012, -0.0009, 0.02)
    depth_noise_base: float = 0.0012
    depth_noise_quadratic: float = 0.0015
    depth_quantization: float = 0.001
    missing_fraction: float = 0.02
    edge_threshold: float = 0.02
    extrinsic_translation_error: float = 0.002
    extrinsic_rotation_error_deg: float = 0.25
    color_gain_std: float = 0.08
    color_offset_std: float = 8.0
    lighting_gradient: float = 0.15
    brightness_jitter: float = 0.03
    seal_strictness: float = 1.0
    seal_failure_prob: float = 0.03
    protective_stop_prob: float = 0.0
    cup_compliance: float = 0.02

    def __post_init__(self):
        for name, (lo, hi) in _GAP_RANGES.items():
            v = getattr(self, name)
            if not (isinstance(v, numbers.Real) and not isinstance(v, bool)
                    and lo <= v <= hi):  # NaN fails every comparison
                raise ValueError(
                    f"RealityGap.{name} must be a finite number in [{lo:g}, {hi:g}], got {v!r}."
                )
        dist = self.distortion
        if not (len(dist) == 5 and all(isinstance(v, numbers.Real) and not isinstance(v, bool)
                                       and abs(v) <= 1.0 for v in dist)):
            raise ValueError(
                f"RealityGap.distortion must be 5 finite lens coefficients (k1, k2, p1, p2, k3) "
                f"each within [-1, 1], got {dist!r}."
            )

    def s(self, value: float) -> float:
        """``value`` scaled by the gap size."""
        return float(value) * float(self.scale)

    def seal_check(self) -> SealCheck:
        """The seal rule: interpolates the sim's defaults towards a strict real cup."""
        sim = SealCheck()
        t = min(max(self.s(self.seal_strictness), 0.0), 1.5)
        return replace(
            sim,
            max_normal_angle_deg=max(5.0, sim.max_normal_angle_deg + t * (12.0 - 20.0)),
            rim_radius=sim.rim_radius + t * (0.013 - sim.rim_radius),
            flatness_tolerance=max(0.0005, sim.flatness_tolerance + t * (0.0015 - 0.003)),
        )
