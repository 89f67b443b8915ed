"""The effects' points of action in the kernel: each hook's fixed-signature pieces, composed over the registry.

An effect names its hook in its descriptor (rig.effects.EffectSpec.hook) and its sim file
(sim_backend/effects/<name>.py) implements that hook's pieces under the names of PIECES. The kernel
calls the composed pieces below and names no effect:

- chained hooks (spool_opening, sensor): each effect's output is the next one's input, in registry order;
- summed hooks (leg_force): the forces add, in registry order;
- hooks with a state of their own (spool_dynamics, input_delay, chamber, stick_slip): at most one effect,
  whose pieces the kernel calls directly; a second one is a kernel change (where does its state go?).

A hook no effect plugs into gets the piece that does nothing (the valve input itself, no force, ...).
Besides the kernel's pieces a hook has setup pieces, which the plant calls in Python when it is built
or reset (sim_backend.plant names no effect either): the spool opening's inverse for the holding input,
the input delay per cylinder and its history, which legs start stuck, the fastest mode the integration
step must resolve. Their PIECES entries say `setup=True`.
The kernel's functions that call these close over KEY, a hash of the composition, the effects' sim
sources and the row layout: numba keeps one cached build per KEY, so a changed registry or effect file
compiles afresh instead of loading stale machine code (sim_backend.jit.keyed).
"""
from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rig.effects import EFFECTS, HOOKS
from sim_backend import effects
from sim_backend.jit import njit
from sim_backend.params import ROW


@njit
def _valve_input_rates(x, x_dot, u, cp, i):
    return u, 0.0, 0.0


@njit
def _valve_input(y, u, cp, i):
    return u[i]


@njit
def _same_opening(x, cp, i):
    return x


@njit
def _undelayed(hist, head, u, delay_steps, out):
    for i in range(6):
        out[i] = u[i]


@njit
def _no_chamber(cp, i):
    return False


@njit
def _no_chamber_force(p1, p2, xe, v, length, expanding, cp, gp, i):
    return 0.0, 0.0, 0.0


@njit
def _unclamped(p1, p2, cp, i):
    return p1, p2


@njit
def _no_force(v, cp, i):
    return 0.0


@njit
def _no_friction(v, slip_sign, stuck, cp, i):
    return 0.0


@njit
def _never_sticks(speed, lam, slip_sign, stuck, cp, i):
    return stuck, slip_sign, 0


@njit
def _rod_itself(prev, stroke, cp, i):
    return stroke


def _same_input(x_eff, cp, i):
    return x_eff


def _no_delay(cp, i):
    return 0.0


def _short_history(delay_steps, u0):
    return np.tile(np.asarray(u0, float), (2, 1)), np.zeros(1, np.int64)


def _starts_moving(cp, i):
    return False


def _no_mode(cp, i):
    return 0.0


def _chain_opening(first, then):
    @njit(cache=False)  # a closure over dispatchers never hits numba's cache; it compiles only with the kernel
    def opening(x, cp, i):
        return then(first(x, cp, i), cp, i)
    return opening


def _chain_sensor(first, then):
    @njit(cache=False)
    def reading(prev, stroke, cp, i):
        return then(prev, first(prev, stroke, cp, i), cp, i)
    return reading


def _sum_forces(first, then):
    @njit(cache=False)
    def force(v, cp, i):
        return first(v, cp, i) + then(v, cp, i)
    return force


def _invert_chain(first, then):
    """The inverse of a chain first -> then: then's inverse first (registry order reversed)."""
    def hold_input(x_eff, cp, i):
        return first(then(x_eff, cp, i), cp, i)
    return hold_input


@dataclass(frozen=True)
class Piece:
    """One function of a hook: its name in the effect's sim file, its signature, how several effects combine
    ((first, then) -> a function of the same signature; None: at most one effect), the piece without any,
    and whether the plant calls it in Python at setup (build, reset) instead of the kernel every step."""

    hook: str
    function: str
    signature: str
    combine: Callable | None
    default: Callable
    setup: bool = False


# the name hooks exports (the kernel's, or the plant's for setup=True) -> piece; the effects of a hook implement
# every piece of it, kernel and setup alike, under `function`
PIECES: dict[str, Piece] = {
    "spool_rates": Piece("spool_dynamics", "spool_rates", "(x, x_dot, u, cp, i) -> (spool, x', x'')", None,
                         _valve_input_rates),
    "spool_position": Piece("spool_dynamics", "spool_position", "(y, u, cp, i) -> spool", None, _valve_input),
    "fastest_mode": Piece("spool_dynamics", "fastest_mode", "(cp, i) -> rad/s the step must resolve (0: none)", None,
                          _no_mode, setup=True),
    "spool_opening": Piece("spool_opening", "effective", "(x, cp, i) -> x_eff", _chain_opening, _same_opening),
    "hold_input": Piece("spool_opening", "hold_input", "(x_eff, cp, i) -> an x giving x_eff (inverse of effective)",
                        _invert_chain, _same_input, setup=True),
    "delayed_input": Piece("input_delay", "push_and_read", "(hist, head, u, delay_steps, out) -> None", None, _undelayed),
    "input_delay_s": Piece("input_delay", "delay_s", "(cp, i) -> s", None, _no_delay, setup=True),
    "input_history": Piece("input_delay", "make_history", "(delay_steps (6,), u0 (6,)) -> (hist (m, 6), head (1,))",
                           None, _short_history, setup=True),
    "chamber_on": Piece("chamber", "is_on", "(cp, i) -> bool", None, _no_chamber),
    "chamber_force": Piece("chamber", "chamber_force",
                           "(p1, p2, x_eff, v, length, expanding, cp, gp, i) -> (F_hyd, P1', P2')", None, _no_chamber_force),
    "chamber_clamped": Piece("chamber", "clamped", "(p1, p2, cp, i) -> (p1, p2)", None, _unclamped),
    "leg_force": Piece("leg_force", "force", "(v, cp, i) -> N", _sum_forces, _no_force),
    "friction_force": Piece("stick_slip", "friction_force", "(v, slip_sign, stuck, cp, i) -> N", None, _no_friction),
    "stick_or_slip": Piece("stick_slip", "stick_or_slip", "(speed, lam, slip_sign, stuck, cp, i) -> (stuck, slip_sign, event)",
                           None, _never_sticks),
    "starts_stuck": Piece("stick_slip", "starts_stuck", "(cp, i) -> bool (at rest after a reset)", None, _starts_moving,
                          setup=True),
    "sensor_position": Piece("sensor", "sensor_position", "(prev, stroke, cp, i) -> reading", _chain_sensor, _rod_itself),
}


def plugged() -> dict[str, tuple[str, ...]]:
    """{hook: the effects plugged into it, in registry order} for every hook of rig.effects.HOOKS."""
    return {hook: tuple(name for name, spec in EFFECTS.items() if spec.hook == hook) for hook in HOOKS}


def pieces_of(hook: str) -> tuple[str, ...]:
    """The function names an effect of `hook` implements in its sim file."""
    return tuple(piece.function for piece in PIECES.values() if piece.hook == hook)


def compose(kernel_name: str, names: tuple[str, ...]):
    """The kernel's piece `kernel_name` over the effects `names` (registry order) of its hook."""
    piece = PIECES[kernel_name]
    if len(names) > 1 and piece.combine is None:
        raise ValueError(f"hook {piece.hook!r} holds one effect (its own state), not {list(names)}: a second one "
                         "is a kernel change (docs/sim.md, 'Adding an effect')")
    functions = []
    for name in names:
        function = getattr(effects.module(name), piece.function, None)
        if function is None:
            raise ValueError(f"sim_backend/effects/{name}.py: hook {piece.hook!r} needs {piece.function}{piece.signature}")
        functions.append(function)
    return functools.reduce(piece.combine, functions) if functions else piece.default


def composition_key(plug: dict[str, tuple[str, ...]]) -> int:
    """A hash of the composition, the sim sources of the effects and of this file, and the row layout."""
    digest = hashlib.sha256(repr((sorted(plug.items()), sorted(ROW.items()))).encode())
    for path in [Path(__file__)] + [Path(effects.module(name).__file__) for name in EFFECTS]:
        digest.update(path.read_bytes())
    return int(digest.hexdigest()[:15], 16)


PLUGGED = plugged()
KEY = composition_key(PLUGGED)
# what the kernel calls and, for the setup pieces, the plant (see PIECES for the signatures)
spool_rates = compose("spool_rates", PLUGGED["spool_dynamics"])
spool_position = compose("spool_position", PLUGGED["spool_dynamics"])
fastest_mode = compose("fastest_mode", PLUGGED["spool_dynamics"])
spool_opening = compose("spool_opening", PLUGGED["spool_opening"])
hold_input = compose("hold_input", PLUGGED["spool_opening"])
delayed_input = compose("delayed_input", PLUGGED["input_delay"])
input_delay_s = compose("input_delay_s", PLUGGED["input_delay"])
input_history = compose("input_history", PLUGGED["input_delay"])
chamber_on = compose("chamber_on", PLUGGED["chamber"])
chamber_force = compose("chamber_force", PLUGGED["chamber"])
chamber_clamped = compose("chamber_clamped", PLUGGED["chamber"])
leg_force = compose("leg_force", PLUGGED["leg_force"])
friction_force = compose("friction_force", PLUGGED["stick_slip"])
stick_or_slip = compose("stick_or_slip", PLUGGED["stick_slip"])
starts_stuck = compose("starts_stuck", PLUGGED["stick_slip"])
sensor_position = compose("sensor_position", PLUGGED["sensor"])
