"""Slots of the compiled sensors (``sensors.c``): state ``SENS_*``, constants ``SENSC_*``.

State (per vehicle): the step counter, this step's readings (model.sensors.SensorSuite's
attributes), the GPS drift, the queue of GPS samples in flight (latency; a ring of
``GPS_QUEUE`` samples of 6), the failed sensors, and a block of ``NOISE_ROWS`` rows of
unit normal deviates with the index of the next row to use. The Python suite draws rows
of 12 from its generator; a row here keeps the first ``NOISE_COLUMNS`` (all a row is ever
read for) and the owner refills the block from the same generator when the C says it is
running out -- numpy fills sequentially, so the deviates are the very same numbers.
Constants: the noise, bias and drift scales, the GPS period and latency in steps;
vehicles with the same ``[sensors]`` and period may share them.
"""

from model.kernel.build import register_constant, register_layout

GPS_QUEUE = 4
"""GPS samples in flight at most: latency // (steps between samples) + 1 must not exceed it."""
NOISE_ROWS = 128
NOISE_COLUMNS = len(register_layout("SENSROW", tuple(f"N{k}" for k in range(9))))
"""Deviates kept per row (``SENSROW_COUNT`` in C): 0-7 the AHRS/rotor/height row, 0-8 a GPS row."""
NOISE_ROW_DRAWN = 12
"""Deviates the Python suite draws per row (model.sensors: ``standard_normal((rows, 12))``)."""
ROWS_PER_STEP = register_constant("SENSOR_ROWS_PER_STEP", 2)
"""Rows a step may use: the AHRS/rotor/height row and, on a GPS step, the GPS row."""

STATE = register_layout("SENS", (
    "STEPS", "ROW", "GPS_NEW", "GPS0", "GPS1", "GPS2", "GPS3", "GPS4", "GPS5",
    "ATT_OK", "ATT0", "ATT1", "ATT2", "RATE0", "RATE1", "RATE2", "ROTOR_OK", "ROTOR", "HEIGHT", "ON_GROUND",
    "DRIFT0", "DRIFT1", "DRIFT2", "Q_HEAD", "Q_LEN", *(f"Q{k}" for k in range(6 * GPS_QUEUE)),
    "FAULT_GPS", "FAULT_ATT", "FAULT_ROTOR", *(f"NOISE{k}" for k in range(NOISE_ROWS * NOISE_COLUMNS)),
))
CONST = register_layout("SENSC", (
    "SA", "SR", "BA", "BR", "ROTOR_NOISE", "HEIGHT_NOISE", "POS_NOISE", "VEL_NOISE", "NOISY_FACTOR",
    "DRIFT_STEP", "EVERY", "LATENCY",
))
GPS_FAULT_CODES = {"none": 0, "lost": 1, "frozen": 2, "noisy": 3}
"""SENS_FAULT_GPS: model.sensors.GpsFault values as numbers."""
