"""MetaWorld's action semantics as an exact, invertible map between actions and commanded set-points.

MetaWorld moves a mocap body that the hand is welded to (``SawyerXYZEnv.set_xyz_action``)::

    delta      = clip(action[:3], -1, 1) * action_scale            # action_scale = 0.01 m
    mocap_pos' = clip(mocap_pos + delta, mocap_low, mocap_high)
    ctrl       = (action[3], -action[3])                           # gripper actuators, ctrlrange [-1, 1]

So the *command* in force at a step is ``(mocap_pos, ctrl[0])``, a point in the 4-D decoder space, and
each action moves it by at most ``action_scale`` per axis. The hand follows the mocap through a soft
weld: it sits ~5 mm from it at rest and lags it by centimetres during fast motion, which is why plans
are made in set-point space and not from the measured hand position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fodmp_metaworld.sim import TaskConstants

#: decoder-space dimension: mocap xyz plus the gripper command
COMMAND_DIM = 4


@dataclass(frozen=True)
class DeltaPositionMapping:
    """Conversions between env actions and commanded points ``(x, y, z, gripper)``."""

    action_scale: float
    mocap_low: np.ndarray
    mocap_high: np.ndarray

    @classmethod
    def from_constants(cls, constants: TaskConstants) -> DeltaPositionMapping:
        return cls(
            action_scale=constants.action_scale,
            mocap_low=np.asarray(constants.mocap_low, dtype=np.float64),
            mocap_high=np.asarray(constants.mocap_high, dtype=np.float64),
        )

    def target(self, command: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The command that ``action`` produces when taken from the command ``command`` (both 4-D)."""
        command = _vector(command, "command")
        action = _vector(action, "action")
        clipped = np.clip(action, -1.0, 1.0)
        xyz = np.clip(command[:3] + clipped[:3] * self.action_scale, self.mocap_low, self.mocap_high)
        return np.concatenate([xyz, clipped[3:]])

    def action(self, command: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The action moving the command ``command`` towards ``target`` (saturating at one step's reach).

        The delta is taken from the command actually in force, not from the previous plan point, so a
        plan that asks for more than ``action_scale`` per step is tracked with a lag but never drifts.
        """
        command = _vector(command, "command")
        target = _vector(target, "target")
        delta = np.clip((target[:3] - command[:3]) / self.action_scale, -1.0, 1.0)
        gripper = np.clip(target[3:], -1.0, 1.0)
        return np.concatenate([delta, gripper]).astype(np.float32)


def _vector(value: np.ndarray, label: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (COMMAND_DIM,):
        raise ValueError(f"{label} must have shape ({COMMAND_DIM},), got {array.shape}")
    return array
