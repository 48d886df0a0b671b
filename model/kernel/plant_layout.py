"""Slots of the compiled plant (``plant.c``): its state ``PLANT_*`` and its constants ``PLANTC_*``.

State (per vehicle, mutable): the 11 states in STATE_NAMES order first (so the
law and the estimator can read ``state + PLANT_X`` as the 11-vector), then the
roll/pitch rates, the servos' applied inputs, the skid flag, the touchdown
speed, the air velocity and the actuator faults (``FAULTED`` is 1 when the
faults object is not ``NO_ACTUATOR_FAULTS``: that path rounds differently), and
the cosine and sine of the yaw ``TRIG_BZ`` (steps) that the last step computed
(the next step's law and guidance need them of the same yaw: model/kernel/airframe.c).
Constants: ``HelicopterModel.set_params``' derived values, in the model's units;
vehicles with the same parameters and period may share one array.
"""

from model.kernel.build import register_layout

STATE = register_layout("PLANT", (
    "X", "Y", "Z", "VX", "VY", "VZ", "BX", "BY", "BZ", "WZ", "WR", "WX", "WY",
    "UA0", "UA1", "UA2", "UA3", "UA4", "ON_GROUND", "TOUCHDOWN", "WIND_X", "WIND_Y", "WIND_Z",
    "FAULTED", "STUCK_MASK", "SLOW_MASK", "TAIL_LOST", "ENGINE_OUT", "SLOW_ALPHA",
    "TRIG_BZ", "COS_YAW", "SIN_YAW",
))
CONST = register_layout("PLANTC", (
    "T", "ALPHA", "DRAG", "G", "GT", "C_LIFT", "C_YAW_COL", "C_YAW_TAIL", "SPH_NEUTRAL", "C_SIDE",
    "RX", "RY", "E1", "E7", "E8", "K1", "K2", "SPH_MIN",
))
