"""Stewart kinematics for the controller (implemented in rig.kinematics, shared with sim_backend)."""
from rig.kinematics import *  # noqa: F401,F403
from rig.kinematics import Geometry, forward, inverse, jacobian, leg_motion, rotation  # noqa: F401
