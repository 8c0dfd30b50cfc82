"""Grasp-and-lift rewards and the success test, vectorised over environments (numpy).

Named presets:

* ``"paper"``: equations 4-7 of the UniDexGrasp++ supplementary,
  ``r = r_reach + r_lift + r_move`` with
  ``r_reach = -w_r * sum_i |x_tip_i - x_obj|``,
  ``f = [sum_i |x_tip_i - x_obj| < lambda_f1] + [d_obj > lambda_0]``,
  ``r_lift = w_l (1 + a_z)`` if ``f == 2``,
  ``r_move = -w_m d_obj + [d_obj < lambda_0] / (1 + w_b d_obj)``.
* ``"reference"``: what the released reference code computes (method.md 3.1): a palm
  distance term, capped distances, the ``+0.9`` offset on the move term, which is given only
  when the hand is grasp-ready, and a lift term gated by a height threshold.
* ``"reference_rest"``: ``"reference"`` with the lift term gated where the reference's vision
  task gates it, 3 mm above the object's resting height, instead of the state task's 3 cm
  above the table top. An object whose origin rests higher than 3 cm (the box at s = 0.10
  rests at 4.25 cm) passes the state task's gate without being lifted, so there the lift
  term pays ``0.1 + 0.1 a_z`` to a hand that merely touches it and nothing for the first
  millimetres of a lift; with this gate it pays only once the origin has risen.
* ``"reference_lifted"``: ``"reference"`` with the lift term paid only while the object is off
  the table: its lowest point 3 mm or more above the table top. Tipping the object onto an edge
  raises its origin (the box at s = 0.10 tipped: 4 cm) and passes both gates above; this one
  it does not.

Heights are relative to the table top (z = 0 in the scene frame): the reference's
``z >= 0.63`` and ``z >= 0.80`` with a table top at 0.6 become 0.03 and 0.20 here.
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: Success tolerance on the object-to-target distance, metres (reference and paper).
SUCCESS_TOLERANCE = 0.05


def _norm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """``np.linalg.norm(x, axis=axis)`` of a real array, bit for bit, without its per-call checks
    (the env calls it four times a step)."""
    return np.sqrt(np.add.reduce(x * x, axis=axis))


@dataclasses.dataclass(frozen=True)
class PaperReward:
    """Supplementary eq. 4-7, with the reference code's lambda_f1 and lambda_0."""

    w_reach: float = 0.5
    w_lift: float = 0.1
    w_move: float = 2.0
    w_bonus: float = 10.0
    lambda_f1: float = 0.6  # on the sum of the five fingertip distances
    lambda_0: float = 0.05

    name = "paper"
    components = ("reach", "lift", "move")

    needs_low_z = False

    def __call__(self, obj_pos, tips, palm, target, a_z, rest_z=None, low_z=None) -> dict[str, np.ndarray]:
        d_fing = _norm(tips - obj_pos[:, None, :], axis=-1).sum(axis=1)
        d_obj = _norm(target - obj_pos, axis=-1)
        flag = (d_fing < self.lambda_f1).astype(np.int8) + (d_obj > self.lambda_0)
        reach = -self.w_reach * d_fing
        lift = np.where(flag == 2, self.w_lift * (1.0 + a_z), 0.0)
        near = d_obj < self.lambda_0
        move = -self.w_move * d_obj + np.where(near, 1.0 / (1.0 + self.w_bonus * d_obj), 0.0)
        return {"reach": reach, "lift": lift, "move": move}


@dataclasses.dataclass(frozen=True)
class ReferenceReward:
    """``compute_hand_reward`` of the released reference code, non-goal-conditioned."""

    w_fing: float = 0.5
    w_palm: float = 1.0
    fing_cap: float = 3.0
    palm_cap: float = 0.5
    fing_ready: float = 0.6
    palm_ready: float = 0.12
    lift_height: float = 0.03  # above the table top (reference: 0.63 with the top at 0.6)
    high_height: float = 0.20  # above the table top (reference: 0.80)
    move_offset: float = 0.9
    w_move: float = 2.0
    w_bonus: float = 10.0
    bonus_dist: float = 0.05

    name = "reference"
    components = ("reach", "palm", "lift", "move", "bonus")
    needs_low_z = False  # whether the env must pass low_z, the object's lowest point (a per-step cost)

    def lifted(self, z, rest_z, low_z) -> np.ndarray:
        """Where the lift term may pay: the object origin ``z`` at or above 3 cm."""
        return z >= self.lift_height

    def __call__(self, obj_pos, tips, palm, target, a_z, rest_z=None, low_z=None) -> dict[str, np.ndarray]:
        """The reward's parts per env. ``rest_z`` (``[N]``, the height at which each env's object
        origin rests on the table) is read by ``reference_rest``'s gate, ``low_z`` (``[N]``, the
        height of the object's lowest point now) by ``reference_lifted``'s."""
        d_fing = np.minimum(_norm(tips - obj_pos[:, None, :], axis=-1).sum(axis=1), self.fing_cap)
        d_palm = np.minimum(_norm(palm - obj_pos, axis=-1), self.palm_cap)
        d_goal = _norm(target - obj_pos, axis=-1)
        ready = (d_fing <= self.fing_ready) & (d_palm <= self.palm_ready)
        z = obj_pos[:, 2]
        lift = np.where(ready & self.lifted(z, rest_z, low_z), 0.1 + 0.1 * a_z, 0.0)
        lift = np.where(ready & (z >= self.high_height), 0.2, lift)
        move = np.where(ready, self.move_offset - self.w_move * d_goal, 0.0)
        bonus = np.where(ready & (d_goal <= self.bonus_dist), 1.0 / (1.0 + self.w_bonus * d_goal), 0.0)
        return {"reach": -self.w_fing * d_fing, "palm": -self.w_palm * d_palm, "lift": lift,
                "move": move, "bonus": bonus}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class ReferenceRestReward(ReferenceReward):
    """:class:`ReferenceReward` with the reference vision task's lift gate: the object's origin
    ``rest_margin`` above its resting height (``object_init_z + 0.003`` there), not 3 cm above
    the table top."""

    rest_margin: float = 0.003

    name = "reference_rest"

    def lifted(self, z, rest_z, low_z) -> np.ndarray:
        if rest_z is None:
            raise ValueError("the reference_rest reward needs rest_z, the resting height of each env's object")
        return z >= np.asarray(rest_z) + self.rest_margin


@dataclasses.dataclass(frozen=True)
class ReferenceLiftedReward(ReferenceReward):
    """:class:`ReferenceReward` whose lift term pays only while the object is off the table: its
    lowest point at least ``clearance`` above the table top (a tipped object stands on the table)."""

    clearance: float = 0.003

    name = "reference_lifted"
    needs_low_z = True

    def lifted(self, z, rest_z, low_z) -> np.ndarray:
        if low_z is None:
            raise ValueError("the reference_lifted reward needs low_z, the height of each env's object's lowest point")
        return np.asarray(low_z) >= self.clearance


REWARDS = {"paper": PaperReward, "reference": ReferenceReward, "reference_rest": ReferenceRestReward,
           "reference_lifted": ReferenceLiftedReward}  # fmt: skip


def make_reward(name: str):
    """The reward preset ``name`` (one of :data:`REWARDS`)."""
    if name not in REWARDS:
        raise ValueError(f"unknown reward preset {name!r}; choose from {sorted(REWARDS)}")
    return REWARDS[name]()


def object_at_target(obj_pos: np.ndarray, target: np.ndarray, tol: float = SUCCESS_TOLERANCE) -> np.ndarray:
    """Whether each object's origin lies within ``tol`` metres of the target."""
    return _norm(target - obj_pos, axis=-1) <= tol
