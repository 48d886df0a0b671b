"""The compiled flight kernel: the per-step equations of the MARVIN airframe in C.

The Python modules of :mod:`model` are the reference implementation and the
fallback; the kernel is a line-by-line port of their per-step code, compiled
without fast-math or FMA contraction so every operation rounds as Python's
floats do, and tests fly the same runs through both (they agree bit for bit
here, asserted to 1e-6 m). :mod:`model.kernel.build` compiles it on first use.
"""
