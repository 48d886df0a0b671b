"""Slots of the compiled wind (``wind.c``): state ``WIND_*``, constants ``WINDC_*``.

State (per vehicle; all of it changes in flight with WindField.set): the mean wind
(model frame, mm/s) and the unit vector turbulence's ``u`` blows along, the turbulence
(``KIND``: 0 none, 1 a MIL-HDBK-1797 level of wind speed ``W20_KT`` at 20 ft, 2 custom
``SIGMA`` m/s and ``LENGTH`` m), the height (in quanta) its scales were evaluated at and
the scales, the Dryden filters, the last turbulence sample, up to ``GUSTS`` gusts in the
order they were added (5 slots each: start s, amplitude m/s, duration s, from deg, up m/s),
and a block of ``NOISE_ROWS`` rows of 3 unit normal deviates with the next row's index
(refilled by the owner from the WindField's generator, as model.wind draws them).
Constants: the period and model.wind's constants; every vehicle may share them (one period).
"""

from model.kernel.build import register_constant, register_layout

GUSTS = 4
"""Gusts blowing (or waiting to) at once; adding one more is refused."""
GUST = register_layout("GUST", ("START", "AMPLITUDE", "DURATION", "FROM", "UP"))
"""The slots of one gust (``GUST_*``, ``GUST_COUNT`` of them) in the state's ``G*`` slots."""
NOISE_ROWS = 128
ROWS_PER_STEP = register_constant("WIND_ROWS_PER_STEP", 1)
"""Rows a turbulent step uses (one row of 3 deviates)."""
KINDS = {"none": 0, "light": 1, "moderate": 1, "severe": 1, "custom": 2}
"""WIND_KIND of each WindParams.turbulence."""

STATE = register_layout("WIND", (
    "MEAN_X", "MEAN_Y", "ALONG_X", "ALONG_Y", "KIND", "W20_KT", "SIGMA", "LENGTH",
    "SCALES_AT", "S_UV", "S_W", "L_UV", "L_W", "U", "V1", "V2", "W1", "W2", "TURB_X", "TURB_Y", "TURB_Z",
    "ROW", "N_GUSTS", *(f"G{k}" for k in range(GUSTS * len(GUST))), *(f"NOISE{k}" for k in range(3 * NOISE_ROWS)),
))
CONST = register_layout("WINDC", ("T", "KNOT_M_S", "FT_M", "MIN_AIRSPEED", "HEIGHT_QUANTUM", "SQRT3"))
