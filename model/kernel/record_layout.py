"""A recorded row (``REC_*``): what ``hero_airframe_step`` writes into a recorder's buffer each step.

The columns of :class:`sitl.runtime.recording.Recorder`'s row, in its order:
the 13 true outputs (the plant's, in ``model.params.OUTPUT_NAMES`` order: mm,
mm/s, steps, steps/s, rpm), the 13 estimated, the 5 inputs commanded (servo
units), the 11 of the reference, the true and the estimated wind (model frame,
mm/s; the estimate NaN when the estimator infers none), the steps flown, 1
while the guidance is idle, then what the vehicle's logic owns -- the
waypoints queued, the buffer capacity, the flow-control flag, hover, flying,
armed -- the saturation flag, and the health bits and failsafe stage. All
float64, flags 0/1.

The airframe's part is read from the parts' states each step; the vehicle's
part (``VEHICLE``) is copied from the airframe's ``RS_VEH*`` slots, which
the recorder sets whenever the vehicle says something changed (an event).
"""

from model.kernel.build import register_layout

_OUTPUTS = ("X", "Y", "Z", "VX", "VY", "VZ", "BX", "BY", "BZ", "WX", "WY", "WZ", "WR")
ROW = register_layout("REC", (
    *(f"OUT_{n}" for n in _OUTPUTS), *(f"EST_{n}" for n in _OUTPUTS),
    "SPC", "SPX", "SPY", "SPH", "STH", *(f"REF{k}" for k in range(11)),
    "WIND_X", "WIND_Y", "WIND_Z", "WIND_EST_X", "WIND_EST_Y", "WIND_EST_Z", "STEP", "IDLE",
    "QUEUED", "CAPACITY", "MAY_SEND", "HOVER", "FLYING", "ARMED", "SATURATED", "HEALTH", "FAILSAFE",
))
VEHICLE = ("QUEUED", "CAPACITY", "MAY_SEND", "HOVER", "FLYING", "ARMED", "HEALTH", "FAILSAFE")
"""The row's columns the vehicle's logic owns, in the order of the airframe's ``RS_VEH0..7`` slots."""
