"""Slots of the composed airframe (``airframe.c``): its own state ``AF_*`` and a lane's watch ``AW_*``.

``AF``: the steps flown (the wind's clock: ``STEPS`` times the plant's period in
whole ms, over 1000, s), whether an input saturated, whether the air was moving
at the last step and the air it was (model frame, mm/s). A lane's per-step row
holds only these: the command sent last is the law's (``LAW_CMD0..4``: the idle
inputs on the ground, which are the guidance's settings ``GS_U_IDLE0..4``), the
drag that turns the estimator's disturbance into its wind estimate the on-board
model's (``PLANTC_DRAG``).

``RS``: a recorder's state, in an array of its own made when a recorder first
attaches (a lane of a batch has none): the rows of its buffer written so far
and the vehicle's part of the row (``VEH0..7``, ``record_layout.VEHICLE``).

``LOG``: one row of a lane's flight log (sitl.runtime.batch.LOG_COLUMNS).

``AW``: what makes a lane of a group need its logic after a step
(:class:`sitl.core.vehicle.Watch`): the steps after which it must run (inf:
never), the arrived / ground / crash flags, the crash thresholds, and ``SETTLE`` (mm, 0: off):
run when the altitude reference rests and the vehicle is within that of it, climbing slower
than that per second (:meth:`sitl.runtime.batch.Lane.watch_settled`).
"""

from model.kernel.build import register_layout

STATE = register_layout("AF", (
    "STEPS", "SATURATED", "AIR_MOVING", "AIR_X", "AIR_Y", "AIR_Z",
))
RECORDER = register_layout("RS", ("ROWS", "VEH0", "VEH1", "VEH2", "VEH3", "VEH4", "VEH5", "VEH6", "VEH7"))
LOG = register_layout("LOG", ("X", "Y", "Z", "VX", "VY", "SPC", "SPX", "SPY", "SPH", "STH", "REF_VX", "REF_VY",
                              "SATURATED"))
"""A flight log's row (``LOG_*``): the true position and horizontal velocity (mm, mm/s), the inputs
commanded (servo units), the reference's horizontal velocity (mm/s), 1 where an input saturated."""
WATCH = register_layout("AW", ("AT_STEP", "ARRIVED", "GROUND", "CRASH", "CRASH_SPEED", "CRASH_TILT", "SETTLE"))
