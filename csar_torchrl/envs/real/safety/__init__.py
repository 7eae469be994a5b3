"""The safety layer between the policy and the hardware: every limit the real robot obeys.

- :class:`SafetyLayer` (:mod:`~csar_torchrl.envs.real.safety.layer`): an ``ArmDriver`` that
  checks every command before the arm gets it; its joint-path check is
  :mod:`~csar_torchrl.envs.real.safety.joint_path`.
- :class:`SafetyGripper` (:mod:`~csar_torchrl.envs.real.safety.gripper`): the same for the
  gripper.
- :class:`SafetyLimits` and :class:`UnsafeCommandError`
  (:mod:`~csar_torchrl.envs.real.safety.limits`); the checks of one command's numbers and of the
  arm's reads are :mod:`~csar_torchrl.envs.real.safety.checks`.
"""

from csar_torchrl.envs.real.safety.gripper import SafetyGripper
from csar_torchrl.envs.real.safety.layer import LoggedCommand, SafetyLayer
from csar_torchrl.envs.real.safety.limits import SafetyLimits, UnsafeCommandError

__all__ = ["LoggedCommand", "SafetyGripper", "SafetyLayer", "SafetyLimits", "UnsafeCommandError"]
