"""Stewart platform kinematics: joint geometry, vectorised inverse kinematics, Jacobian, Newton-Raphson FK."""
from __future__ import annotations

from dataclasses import dataclass
from math import cos, sin

import numpy as np

from rig import portable
from rig.config import RigConfig
from rig.errors import UserError


class KinematicsError(UserError):
    """A pose or set of lengths the kinematics cannot handle (unreachable, singular, no convergence)."""


def rotation(alpha, beta, gamma) -> np.ndarray:
    """Bryant x-y-z rotation R = Rx(alpha) Ry(beta) Rz(gamma); broadcasts over leading axes -> (..., 3, 3).

    The paper prints element (1,3) as cos(beta); it is sin(beta).
    """
    ca, sa = portable.cos(alpha), portable.sin(alpha)
    cb, sb = portable.cos(beta), portable.sin(beta)
    cg, sg = portable.cos(gamma), portable.sin(gamma)
    return np.stack(
        [
            np.stack([cb * cg, -cb * sg, sb], axis=-1),
            np.stack([ca * sg + sa * sb * cg, ca * cg - sa * sb * sg, -sa * cb], axis=-1),
            np.stack([sa * sg - ca * sb * cg, sa * cg + ca * sb * sg, ca * cb], axis=-1),
        ],
        axis=-2,
    )


def angular_rate_matrix(alpha, beta) -> np.ndarray:
    """T with omega (base frame) = T @ [alpha', beta', gamma'] for Bryant x-y-z angles -> (..., 3, 3)."""
    ca, sa = portable.cos(alpha), portable.sin(alpha)
    cb, sb = portable.cos(beta), portable.sin(beta)
    one, zero = np.ones_like(ca), np.zeros_like(ca)
    return np.stack(
        [
            np.stack([one, zero, sb], axis=-1),
            np.stack([zero, ca, -sa * cb], axis=-1),
            np.stack([zero, sa, ca * cb], axis=-1),
        ],
        axis=-2,
    )


def angular_rate_matrix_dot(alpha, beta, alpha_dot, beta_dot) -> np.ndarray:
    """Time derivative of T."""
    ca, sa = portable.cos(alpha), portable.sin(alpha)
    cb, sb = portable.cos(beta), portable.sin(beta)
    zero = np.zeros_like(ca)
    return np.stack(
        [
            np.stack([zero, zero, cb * beta_dot], axis=-1),
            np.stack([zero, -sa * alpha_dot, -ca * cb * alpha_dot + sa * sb * beta_dot], axis=-1),
            np.stack([zero, ca * alpha_dot, -sa * cb * alpha_dot - ca * sb * beta_dot], axis=-1),
        ],
        axis=-2,
    )


def generated_joints(radius: float, half_spacing: float, centres_deg: tuple[float, ...], sign: int) -> np.ndarray:
    """Six joints on a circle, in pairs about the given centre angles; sign orders the pair."""
    angles = []
    for centre in np.deg2rad(centres_deg):
        angles += [centre - sign * half_spacing, centre + sign * half_spacing]
    angles = np.array(angles)
    return np.stack([radius * portable.cos(angles), radius * portable.sin(angles), np.zeros(6)], axis=-1)


@dataclass(frozen=True)
class Geometry:
    """Joint coordinates and leg limits; home is the pose with every leg at mid-stroke."""

    base_joints: np.ndarray  # (6, 3) b_i in the base frame, m
    top_joints: np.ndarray  # (6, 3) p_i in the top frame, m
    home_height_m: float  # z of the top frame origin at home
    retracted_length_m: float
    stroke_m: float

    @classmethod
    def from_config(cls, cfg: RigConfig) -> "Geometry":
        plat, cyl = cfg.platform, cfg.cylinders
        if plat.base_joints_m is not None:
            base, top = np.array(plat.base_joints_m, float), np.array(plat.top_joints_m, float)
        else:
            # Leg 2k+1 and 2k+2 start at base pair k (centred at 120k deg) and split to the
            # neighbouring top pairs (centred at 120k -+ 60 deg): the usual 6-6 arrangement.
            base = generated_joints(plat.base_radius_m, plat.base_half_spacing_rad, (0, 0, 120, 120, 240, 240)[::2], 1)
            top_angles = []
            for k in range(3):
                centre = np.deg2rad(120 * k)
                top_angles += [centre - np.deg2rad(60) + plat.top_half_spacing_rad, centre + np.deg2rad(60) - plat.top_half_spacing_rad]
            top_angles = np.array(top_angles)
            r = plat.top_radius_m
            top = np.stack([r * portable.cos(top_angles), r * portable.sin(top_angles), np.zeros(6)], axis=-1)
        planar = top[:, :2] - base[:, :2]
        dz = top[:, 2] - base[:, 2]
        mid = cyl.mid_length_m
        reach = mid**2 - np.sum(planar**2, axis=1)
        if np.any(reach <= 0):
            raise KinematicsError("platform geometry: mid-stroke legs are too short to reach the top joints")
        heights = np.sqrt(reach) - dz
        if np.ptp(heights) > 1e-9:
            raise KinematicsError(
                "platform geometry: no home pose puts every leg at mid-stroke (joints not symmetric); "
                f"heights per leg {np.round(heights, 4).tolist()}"
            )
        return cls(base, top, float(heights.mean()), cyl.retracted_length_m, cyl.stroke_m)

    @property
    def min_length_m(self) -> float:
        return self.retracted_length_m

    @property
    def max_length_m(self) -> float:
        return self.retracted_length_m + self.stroke_m


def leg_vectors(geom: Geometry, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leg vectors L_i = d + R p_i - b_i (..., 6, 3) and rotated top joints R p_i (..., 6, 3)."""
    pose = np.asarray(pose, float)
    R = rotation(pose[..., 3], pose[..., 4], pose[..., 5])
    r = np.einsum("...jk,ik->...ij", R, geom.top_joints)
    d = pose[..., :3].copy()
    d[..., 2] += geom.home_height_m
    return d[..., None, :] + r - geom.base_joints, r


def rotation_one(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """rotation() for one pose with scalar math (the per-tick fast path)."""
    ca, sa, cb, sb, cg, sg = cos(alpha), sin(alpha), cos(beta), sin(beta), cos(gamma), sin(gamma)
    return np.array([
        [cb * cg, -cb * sg, sb],
        [ca * sg + sa * sb * cg, ca * cg - sa * sb * sg, -sa * cb],
        [sa * sg - ca * sb * cg, sa * cg + ca * sb * sg, ca * cb],
    ])


def inverse(geom: Geometry, pose: np.ndarray) -> np.ndarray:
    """Leg lengths (..., 6), m, for poses (..., 6) measured from home (Eq. 2)."""
    pose = np.asarray(pose, float)
    if pose.ndim == 1:
        R = rotation_one(pose[3], pose[4], pose[5])
        L = geom.top_joints @ R.T + (pose[:3] + (0.0, 0.0, geom.home_height_m) - geom.base_joints)
        return np.sqrt((L * L).sum(axis=1))
    L, _ = leg_vectors(geom, pose)
    return np.sqrt(np.einsum("...ij,...ij->...i", L, L))


def _jacobian_one(geom: Geometry, pose: np.ndarray) -> np.ndarray:
    a, b = pose[3], pose[4]
    r = geom.top_joints @ rotation_one(a, b, pose[5]).T
    L = r + (pose[:3] + (0.0, 0.0, geom.home_height_m) - geom.base_joints)
    n = L / np.sqrt((L * L).sum(axis=1))[:, None]
    moment = np.empty((6, 3))
    moment[:, 0] = r[:, 1] * n[:, 2] - r[:, 2] * n[:, 1]
    moment[:, 1] = r[:, 2] * n[:, 0] - r[:, 0] * n[:, 2]
    moment[:, 2] = r[:, 0] * n[:, 1] - r[:, 1] * n[:, 0]
    ca, sa, cb, sb = cos(a), sin(a), cos(b), sin(b)
    T = np.array([[1.0, 0.0, sb], [0.0, ca, -sa * cb], [0.0, sa, ca * cb]])
    J = np.empty((6, 6))
    J[:, :3] = n
    J[:, 3:] = moment @ T
    return J


def jacobian(geom: Geometry, pose: np.ndarray) -> np.ndarray:
    """J with l' = J q' (..., 6, 6); rows [n_i, (R p_i x n_i) T]."""
    pose = np.asarray(pose, float)
    if pose.ndim == 1:
        return _jacobian_one(geom, pose)
    L, r = leg_vectors(geom, pose)
    n = L / np.linalg.norm(L, axis=-1, keepdims=True)
    T = angular_rate_matrix(pose[..., 3], pose[..., 4])
    moment = np.cross(r, n)
    return np.concatenate([n, np.einsum("...ij,...jk->...ik", moment, T)], axis=-1)


def leg_motion(geom: Geometry, pose, pose_dot, pose_ddot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic leg length, velocity and acceleration (each (..., 6)) from pose and its derivatives."""
    pose, pose_dot, pose_ddot = (np.asarray(a, float) for a in (pose, pose_dot, pose_ddot))
    L, r = leg_vectors(geom, pose)
    length = np.linalg.norm(L, axis=-1)
    n = L / length[..., None]
    a, b = pose[..., 3], pose[..., 4]
    T = angular_rate_matrix(a, b)
    T_dot = angular_rate_matrix_dot(a, b, pose_dot[..., 3], pose_dot[..., 4])
    omega = np.einsum("...ij,...j->...i", T, pose_dot[..., 3:])
    omega_dot = np.einsum("...ij,...j->...i", T, pose_ddot[..., 3:]) + np.einsum("...ij,...j->...i", T_dot, pose_dot[..., 3:])
    w = omega[..., None, :]
    L_dot = pose_dot[..., None, :3] + np.cross(w, r)
    L_ddot = pose_ddot[..., None, :3] + np.cross(omega_dot[..., None, :], r) + np.cross(w, np.cross(w, r))
    velocity = np.einsum("...ij,...ij->...i", n, L_dot)
    accel = np.einsum("...ij,...ij->...i", n, L_ddot) + (np.einsum("...ij,...ij->...i", L_dot, L_dot) - velocity**2) / length
    return length, velocity, accel


@dataclass(frozen=True)
class ForwardResult:
    pose: np.ndarray
    iterations: int
    residual_m: float
    condition: float


def forward(geom: Geometry, lengths, guess=None, tol_m: float = 1e-9, max_iter: int = 50) -> ForwardResult:
    """Pose from leg lengths by Newton-Raphson from `guess` (default home)."""
    target = np.asarray(lengths, float).reshape(6)
    q = np.zeros(6) if guess is None else np.asarray(guess, float).reshape(6).copy()
    for iteration in range(1, max_iter + 1):
        residual = inverse(geom, q) - target
        if np.max(np.abs(residual)) < tol_m:
            J = jacobian(geom, q)
            return ForwardResult(q, iteration - 1, float(np.max(np.abs(residual))), float(np.linalg.cond(J)))
        if np.max(np.abs(q)) > 10.0:
            break
        J = jacobian(geom, q)
        try:
            q = q - np.linalg.solve(J, residual)
        except np.linalg.LinAlgError:
            raise KinematicsError(f"forward kinematics: singular Jacobian at pose {np.round(q, 6).tolist()}") from None
    residual = inverse(geom, q) - target
    if np.max(np.abs(residual)) < tol_m:
        return ForwardResult(q, max_iter, float(np.max(np.abs(residual))), float(np.linalg.cond(jacobian(geom, q))))
    raise KinematicsError(
        f"forward kinematics did not converge in {max_iter} iterations (residual {np.max(np.abs(residual)):.3g} m); "
        "lengths may be unreachable or the guess too far"
    )


SINGULAR_CONDITION = 1e4


def check_lengths(geom: Geometry, lengths: np.ndarray, margin_m: float = 0.0) -> list[str]:
    """Stroke violations of one set of leg lengths, as readable strings (empty when all fit)."""
    out = []
    lo, hi = geom.min_length_m + margin_m, geom.max_length_m - margin_m
    for i, length in enumerate(np.asarray(lengths, float).reshape(6), start=1):
        if not np.isfinite(length):
            out.append(f"leg {i}: length is not finite")
        elif length < lo:
            out.append(f"leg {i}: length {length:.4f} m below {lo:.4f} m (stroke {length - geom.min_length_m:+.4f} m)")
        elif length > hi:
            out.append(f"leg {i}: length {length:.4f} m above {hi:.4f} m (stroke {length - geom.min_length_m:+.4f} m)")
    return out
