"""Transcendental functions with the same bits on every x86-64 machine, for the controller and its references.

numpy picks its sin/cos/pow/tanh loops by the CPU it runs on (Intel's SVML on AVX-512, its own SIMD
or the C library elsewhere), so the last bits of a reference depend on the machine. A log recorded on
one CI machine then fails the bit-exact replay on another (seen: 1-8 ulp in the desired pose and
strokes, 74 commands of tests/logs/hil-can.arrows). These go through the C library's libm element by
element instead: slower (about 0.1 us a value) but the same everywhere. Use them wherever a value
ends up in a command the committed logs replay (trajectory, kinematics, laws); analysis code need not.
"""
from __future__ import annotations

import math

import numpy as np


def _each(fn, x):
    """fn over every element of x (float for a scalar, a float array of x's shape otherwise)."""
    if np.ndim(x) == 0:
        return fn(float(x))
    a = np.asarray(x, dtype=float)
    return np.fromiter(map(fn, a.ravel().tolist()), dtype=float, count=a.size).reshape(a.shape)


def sin(x):
    return _each(math.sin, x)


def cos(x):
    return _each(math.cos, x)


def tanh(x):
    return _each(math.tanh, x)


def power(x, exponent: float):
    """x ** exponent by libm's pow (x * x is exact in numpy already: keep using it for squares)."""
    return _each(lambda v: math.pow(v, exponent), x)
