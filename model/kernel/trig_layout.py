"""Constants of ``physics.h``'s ``hero_sincos_steps``: model.units' ``sincos_steps``, defined there once.

``SINCOS_S0..5`` are ``SIN_POLY``, ``SINCOS_C0..5`` ``COS_POLY``, ``SINCOS_ROUND`` and ``SINCOS_HUGE``
the rounding constant and the bound of the reduction (written into ``layout.h`` as exact hexadecimal
literals).
"""

from model.kernel.build import register_constant
from model.units import COS_POLY, SIN_POLY, SINCOS_HUGE, SINCOS_ROUND

for _k, _v in enumerate(SIN_POLY):
    register_constant(f"SINCOS_S{_k}", _v)
for _k, _v in enumerate(COS_POLY):
    register_constant(f"SINCOS_C{_k}", _v)
register_constant("SINCOS_ROUND", SINCOS_ROUND)
register_constant("SINCOS_HUGE", SINCOS_HUGE)
