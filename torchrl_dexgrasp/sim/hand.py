"""The Shadow Hand, read from the assets installed with gymnasium-robotics.

Nothing of the model is copied into this project: the XML fragments and STL meshes are
included by absolute path from the installed ``gymnasium_robotics`` package, whose
``envs/assets/LICENSE.md`` (Apache-2.0, ShadowRobot / Vikash Kumar) covers them.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco

#: The 22 finger joints, in the order of the observation (reference code order).
FINGER_JOINTS: tuple[str, ...] = (
    "FFJ3", "FFJ2", "FFJ1", "FFJ0",
    "MFJ3", "MFJ2", "MFJ1", "MFJ0",
    "RFJ3", "RFJ2", "RFJ1", "RFJ0",
    "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
    "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
)  # fmt: skip

#: The 18 finger position actuators, in the order of ``action[6:24]``.
FINGER_ACTUATORS: tuple[str, ...] = (
    "FFJ3", "FFJ2", "FFJ1",
    "MFJ3", "MFJ2", "MFJ1",
    "RFJ3", "RFJ2", "RFJ1",
    "LFJ4", "LFJ3", "LFJ2", "LFJ1",
    "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
)  # fmt: skip

#: The five distal bodies, in the order of every per-fingertip observation.
FINGERTIP_BODIES: tuple[str, ...] = ("ffdistal", "mfdistal", "rfdistal", "lfdistal", "thdistal")

#: The J0-J1 coupling tendons that are kept (each a tendon-limit constraint).
COUPLING_TENDONS: tuple[str, ...] = ("T_FFJ1c", "T_MFJ1c", "T_RFJ1c", "T_LFJ1c")

PREFIX = "robot0:"


def assets_dir() -> Path:
    """Directory ``gymnasium_robotics/envs/assets`` of the installed package."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or spec.origin is None:
        raise ImportError(
            "gymnasium-robotics is required: it provides the Shadow Hand model files "
            "(pip install gymnasium-robotics)."
        )
    path = Path(spec.origin).parent / "envs" / "assets"
    if not (path / "hand" / "robot.xml").is_file():
        raise FileNotFoundError(f"Shadow Hand model not found under {path}/hand")
    return path


def load_hand_spec(palm_mass: float = 4.0) -> mujoco.MjSpec:
    """The Shadow Hand without forearm and wrist joints, as an ``MjSpec`` rooted at the palm.

    Keeps the 22 finger joints, the 18 finger position actuators and the 4 J0-J1 coupling
    tendons; drops the wrist joints, their actuators, sensors and tendons, the other 36
    single-joint limit tendons (their limits duplicate the joint ranges) and the jointpos /
    touch sensors (the scene adds its own).

    Args:
        palm_mass: mass of the palm body in kg; the reference code sets 4 kg.
    """
    root = assets_dir()
    hand = root / "hand"
    xml = f"""
    <mujoco>
      <compiler angle="radian" meshdir="{root / "stls" / "hand"}"/>
      <include file="{hand / "shared.xml"}"/>
      <asset><include file="{hand / "shared_asset.xml"}"/></asset>
      <worldbody><include file="{hand / "robot.xml"}"/></worldbody>
    </mujoco>"""
    spec = mujoco.MjSpec.from_string(xml)
    # shared.xml authors these; an attached child must not, or attach warns of a conflict
    for field in ("njmax", "nconmax", "nuser_jnt", "nuser_site", "nuser_tendon", "nuser_sensor",
                  "nuser_actuator"):  # fmt: skip
        setattr(spec, field, -1)
    for name in ("WRJ1", "WRJ0"):
        spec.delete(spec.actuator(PREFIX + "A_" + name))
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    for tendon in list(spec.tendons):
        if tendon.name.removeprefix(PREFIX) not in COUPLING_TENDONS:
            spec.delete(tendon)
    for name in ("WRJ1", "WRJ0"):
        spec.delete(spec.joint(PREFIX + name))
    palm = spec.body(PREFIX + "palm")
    palm.mass = palm_mass
    return spec
