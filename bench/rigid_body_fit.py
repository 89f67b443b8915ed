"""How well a leg-space expansion and a rigid body describe the coupled stand-in: band-limited equation error per leg.

The diagnosis estimates the platform's pull as a first-order expansion about home in leg space (coupling_fit.
estimate_matrix: the others' accelerations, strokes, velocity products, acceleration-stroke products, constant
weights). This bench fits, on the same exact-sensor logs (ident + real, held-out run apart), that expansion and the
rigid-body equations with the stand-in's own layout: leg forces = A^-T (body wrench of the measured pose's motion) +
each rod's mass times its acceleration, with the payload's mass (fixed to 1: the force scale is the legs' own),
first moment and inertia tensor and the rod mass linear, beside each leg's own force law (command and velocity per
direction, a constant). The poses come from the strokes by the layout's forward kinematics. Cases: the clean coupled
stand-in with each leg's retraction law equal to its expansion law, and with Table 3's laws (docs/diagnosis.md,
"The limit"). The held-out figure is what a pull model built on each would carry into the windows. Errors in
m/s^2 (the accelerations are ~0.4 m/s^2 RMS). The last line is one JSON object.

    python bench/rigid_body_fit.py [--seed 3008]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

ROOT = Path(__file__).resolve().parents[1]
sys.path[0:0] = [str(ROOT), str(ROOT / "tests" / "standin")]

import foreign_rig as fr  # noqa: E402
from identification.diagnosis import coupling_fit  # noqa: E402
from identification.diagnosis.data import read_arrays  # noqa: E402

GRAVITY = np.array([0.0, 0.0, -fr.G])
SMOOTH = dict(window_length=11, polyorder=3, axis=0, mode="interp")
FIT, HELD = ("ident", "real"), ("hold",)


def rotations(angles: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll) of (N, 3) angles, the stand-in's convention."""
    cr, sr = np.cos(angles[:, 0]), np.sin(angles[:, 0])
    cp, sp = np.cos(angles[:, 1]), np.sin(angles[:, 1])
    cy, sy = np.cos(angles[:, 2]), np.sin(angles[:, 2])
    return np.stack([np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
                     np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
                     np.stack([-sp, cp * sr, cp * cr], -1)], axis=1)


def leg_vectors(pose: np.ndarray, base: np.ndarray, top: np.ndarray, height: float):
    """(lengths (N, 6), leg vectors (N, 6, 3), rotated top joints (N, 6, 3)) at (N, 6) poses."""
    arms = np.einsum("nab,lb->nla", rotations(pose[:, 3:]), top)
    legs = pose[:, None, :3] + np.array([0.0, 0.0, height]) + arms - base[None]
    return np.linalg.norm(legs, axis=-1), legs, arms


def forward(lengths: np.ndarray, base, top, height, iterations: int = 6) -> np.ndarray:
    """(N, 6) poses of (N, 6) leg lengths by Newton's method from the start pose (numerical Jacobian)."""
    pose = np.zeros_like(lengths)
    for _ in range(iterations):
        now = leg_vectors(pose, base, top, height)[0]
        jac = np.empty(lengths.shape + (6,))
        for k in range(6):
            step = np.zeros(6)
            step[k] = 1e-6
            jac[:, :, k] = (leg_vectors(pose + step, base, top, height)[0] - now) / 1e-6
        pose = pose + np.linalg.solve(jac, (lengths - now)[..., None])[..., 0]
    return pose


def tick_rate(series: np.ndarray, dt: float) -> np.ndarray:
    """Mean rate over each tick of a series given at the samples (the last tick repeats)."""
    out = np.empty_like(series)
    out[:-1] = np.diff(series, axis=0) / dt
    out[-1] = out[-2]
    return out


def rigid_body_columns(log, base, top, height):
    """(own (N, 6, 5), demand (N, 6, 11)): each leg's own law features, and the leg forces per unit of each
    rigid-body parameter [mass, first moment (3), inertia xx yy zz xy xz yz, rod mass], in band."""
    dt = log.dt
    smooth = savgol_filter(log.pos.T, **SMOOTH)
    home = leg_vectors(np.zeros((1, 6)), base, top, height)[0][0]
    pose = forward(smooth - fr.MID_M + home, base, top, height)
    rot = rotations(pose[:, 3:])
    rot_rate = savgol_filter(rot.reshape(len(rot), 9), deriv=1, delta=dt, **SMOOTH).reshape(-1, 3, 3)
    spin = np.einsum("nab,ncb->nac", rot_rate, rot)
    omega = np.stack([spin[:, 2, 1], spin[:, 0, 2], spin[:, 1, 0]], axis=1)
    linear = tick_rate(savgol_filter(pose[:, :3], deriv=1, delta=dt, **SMOOTH), dt) - GRAVITY
    angular = tick_rate(omega, dt)
    middle = 0.5 * (pose + np.vstack([pose[1:], pose[-1:]]))
    omega = 0.5 * (omega + np.vstack([omega[1:], omega[-1:]]))
    rot = rotations(middle[:, 3:])
    _, legs, arms = leg_vectors(middle, base, top, height)
    axes = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    wrench_rows = np.concatenate([axes, np.cross(arms, axes)], axis=-1)  # l' = A (v, omega); A^T f is the wrench
    wrench = np.zeros((len(pose), 6, 10))
    wrench[:, :3, 0] = linear
    for k in range(3):  # first moment along the top's axis k, rotated with it
        moment = rot[:, :, k]
        wrench[:, :3, 1 + k] = np.cross(angular, moment) + np.cross(omega, np.cross(omega, moment))
        wrench[:, 3:, 1 + k] = np.cross(moment, linear)
    for k, (a, b) in enumerate(((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
        unit = np.zeros((3, 3))
        unit[a, b] = unit[b, a] = 1.0
        inertia = np.einsum("nab,bc,ndc->nad", rot, unit, rot)
        wrench[:, 3:, 4 + k] = (np.einsum("nab,nb->na", inertia, angular)
                                + np.cross(omega, np.einsum("nab,nb->na", inertia, omega)))
    demand = np.concatenate([np.linalg.solve(np.transpose(wrench_rows, (0, 2, 1)), wrench),
                             tick_rate(savgol_filter(smooth, deriv=1, delta=dt, **SMOOTH), dt)[..., None]], axis=-1)
    velocity = tick_rate(smooth, dt)
    u = log.applied_u().T
    up = (velocity > 1e-3) | ((np.abs(velocity) <= 1e-3) & (u >= 0))
    own = np.stack([u * up, u * ~up, -velocity * up, -velocity * ~up, np.ones_like(u)], axis=-1)
    band = lambda a: np.moveaxis(coupling_fit.in_band(np.moveaxis(a, 0, -1), log.rate_hz), -1, 0)
    return band(own), band(demand)


def rigid_body_errors(logs: dict, platform: fr.Platform) -> tuple[np.ndarray, np.ndarray]:
    """Per leg, RMS equation error in m/s^2 (force error over the leg's home mass) on the fit and the held-out logs."""
    base, top = platform.joints()
    blocks = {name: rigid_body_columns(log, base, top, platform.height_m) for name, log in logs.items()}

    def system(names):
        own = np.concatenate([blocks[n][0] for n in names])
        demand = np.concatenate([blocks[n][1] for n in names])
        rows = own.shape[0]
        design, target = np.zeros((6 * rows, 40)), np.zeros(6 * rows)
        for leg in range(6):
            span = slice(leg * rows, (leg + 1) * rows)
            design[span, 5 * leg:5 * leg + 5] = own[:, leg]
            design[span, 30:] = -demand[:, leg, 1:]
            target[span] = demand[:, leg, 0]
        return design, target, rows

    design, target, rows = system(FIT)
    theta, *_ = np.linalg.lstsq(design, target, rcond=None)
    scale = home_leg_mass(platform, theta)
    out = []
    for names in (FIT, HELD):
        d, t, n = system(names)
        left = (t - d @ theta).reshape(6, n)
        out.append(np.sqrt(np.mean(left ** 2, axis=1)) / scale)
    return out[0], out[1]


def home_leg_mass(platform: fr.Platform, theta: np.ndarray) -> np.ndarray:
    """(6,) the diagonal of the fitted leg-space mass matrix at home (the body per unit mass and the rods)."""
    base, top = platform.joints()
    _, legs, arms = leg_vectors(np.zeros((1, 6)), base, top, platform.height_m)
    axes = legs / np.linalg.norm(legs, axis=-1, keepdims=True)
    rows = np.concatenate([axes, np.cross(arms, axes)], axis=-1)[0]
    moment, inertia6, rod = theta[30:33], theta[33:39], theta[39]
    inertia = np.array([[inertia6[0], inertia6[3], inertia6[4]], [inertia6[3], inertia6[1], inertia6[5]],
                        [inertia6[4], inertia6[5], inertia6[2]]])
    cross = np.array([[0, -moment[2], moment[1]], [moment[2], 0, -moment[0]], [-moment[1], moment[0], 0]])
    body = np.block([[np.eye(3), -cross], [cross, inertia]])
    inverse = np.linalg.inv(rows)
    return np.diag(inverse.T @ body @ inverse) + rod


def expansion_errors(logs: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per leg, RMS equation error in m/s^2 of the diagnosis' leg-space regression (its own-effect features included)."""
    blocks = {name: coupling_fit.regression_blocks(log, fr.MID_M, own_effects=True) for name, log in logs.items()}

    def rows(names, leg):
        own = np.vstack([blocks[n][0][leg] for n in names])
        cross = np.vstack([np.delete(blocks[n][1], leg, axis=1) for n in names])
        return np.hstack([own, cross]), np.concatenate([blocks[n][2][leg] for n in names])

    fit_err, held_err = np.zeros(6), np.zeros(6)
    for leg in range(6):
        design, target = rows(FIT, leg)
        theta, *_ = np.linalg.lstsq(design, target, rcond=None)
        fit_err[leg] = np.sqrt(np.mean((target - design @ theta) ** 2))
        design, target = rows(HELD, leg)
        held_err[leg] = np.sqrt(np.mean((target - design @ theta) ** 2))
    return fit_err, held_err


def case_logs(seed: int, laws) -> dict:
    rig = fr.StandIn(convention=0, coupled=True, seed=seed, noise_m=0.0, adc_bits=24, laws=laws)
    with tempfile.TemporaryDirectory() as tmp:
        logs = {}
        for name, run in fr.diagnosis_logs(rig, seed).items():
            fr.write_csv(Path(tmp) / f"{name}.csv", run)
            logs[name] = replace(read_arrays(Path(tmp) / f"{name}.csv"), command_delay_ticks=0)
    return logs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3008)
    args = parser.parse_args()
    cases = {"equal_laws": tuple((expanding, expanding) for expanding, _ in fr.TABLE3), "table3_laws": None}
    out = {"bench": "rigid_body_fit", "seed": args.seed}
    for i, (name, laws) in enumerate(cases.items()):
        print(f"[{i + 1}/{len(cases)}] {name}: simulating the exact-sensor coupled stand-in and fitting ...",
              file=sys.stderr, flush=True)
        logs = case_logs(args.seed, laws)
        row = {}
        for model, (fit_err, held_err) in (("expansion", expansion_errors(logs)),
                                           ("rigid_body", rigid_body_errors(logs, fr.Platform()))):
            row[model] = {"fit_m_s2": [round(float(v), 4) for v in fit_err],
                          "held_out_m_s2": [round(float(v), 4) for v in held_err]}
            print(f"    {model:<10} fit {row[model]['fit_m_s2']}  held-out {row[model]['held_out_m_s2']}",
                  file=sys.stderr, flush=True)
        row["held_out_ratio"] = round(float(np.median(np.array(row["expansion"]["held_out_m_s2"])
                                                      / np.array(row["rigid_body"]["held_out_m_s2"]))), 2)
        out[name] = row
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
