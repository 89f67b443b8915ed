"""Stand-in rig for developing the diagnosis: six independent 1 kHz cylinders with hidden effects in forms unlike the candidates."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.data import LogArrays

TABLE3 = [((15.4, 0.7), (13.2, 0.8)), ((15.2, 0.7), (13.0, 0.8)), ((15.2, 0.7), (13.2, 0.8)),
          ((15.4, 0.7), (13.4, 0.8)), ((15.6, 0.7), (13.4, 0.8)), ((15.2, 0.7), (13.0, 0.8))]
KP = 25.0
QUANTUM = 0.33 / 4096


def scm_like(n: int, rate: float, rng) -> np.ndarray:
    """Band-limited random reference, 20 mm peak, 0.1-5 Hz."""
    spec = np.zeros(n // 2 + 1, complex)
    f = np.fft.rfftfreq(n, 1 / rate)
    band = (f > 0.1) & (f < 5)
    spec[band] = np.exp(2j * np.pi * rng.random(band.sum())) / np.maximum(f[band], 0.5)
    x = np.fft.irfft(spec, n)
    return 0.15 + 0.02 * x / np.max(np.abs(x))


def waypoints(n: int, rate: float, rng) -> np.ndarray:
    t = np.arange(n) / rate
    levels = 0.15 + rng.uniform(-0.03, 0.03, size=int(t[-1] // 3) + 2)
    k = (t // 3).astype(int)
    s = np.clip((t % 3) / 1.0, 0, 1)
    s = s * s * (3 - 2 * s)
    return levels[k] + (levels[k + 1] - levels[k]) * s


def run(ref: np.ndarray, effect: str | None, params: dict, affected: set[int], rate=100.0, seed=0,
        feedforward=0.0, name="log") -> LogArrays:
    """Closed loop (P + optional velocity feedforward), u_k applied over [t_k+1, t_k+2), 1 ms plant."""
    rng = np.random.default_rng(seed)
    n = ref.shape[1]
    sub = 10
    dt = 1 / rate / sub
    pos_log, u_log = np.zeros((6, n)), np.zeros((6, n))
    x = ref[:, 0].copy()
    v = np.zeros(6)
    spool = np.zeros(6); spool_v = np.zeros(6); pres = np.zeros(6)
    play = x.copy()
    delay_s = params.get("delay_s", 0.0)
    hist_len = int(delay_s / dt) + 3
    history = np.zeros((hist_len, 6))
    u_held = np.zeros(6)
    ref_vel = np.gradient(ref, axis=1) * rate
    for k in range(n):
        meas_true = play if effect == "backlash" else x
        meas = np.round((meas_true + rng.normal(0, 15e-6, 6)) / QUANTUM) * QUANTUM
        pos_log[:, k] = meas
        u_new = np.clip(KP * (ref[:, k] - meas) + feedforward * ref_vel[:, k], -10, 10)
        for j in range(sub):
            history = np.roll(history, 1, axis=0)
            history[0] = u_held
            cmd = history[0].copy()
            if effect == "delay":
                steps = delay_s / dt
                i0 = int(np.floor(steps)); f = steps - i0
                delayed = (1 - f) * history[i0] + f * history[i0 + 1]
                cmd = np.where(aff_mask(affected), delayed, cmd)
            cmd = effect_on_command(effect, params, cmd, affected, dt, state=(spool, spool_v))
            for c in range(6):
                (we, ze), (wr, zr) = TABLE3[c]
                expanding = v[c] > 0 if abs(v[c]) > 0.001 else cmd[c] >= 0
                wn, zeta = (we, ze) if expanding else (wr, zr)
                acc = wn * wn / KP * cmd[c] - 2 * zeta * wn * v[c]
                if c + 1 in affected:
                    acc = plant_effect(effect, params, acc, v, c, pres, dt, wn, zeta, cmd[c])
                v[c] += dt * acc
                x[c] += dt * v[c]
            if effect == "backlash":
                w = params["width_m"]
                play = np.where(aff_mask(affected), np.clip(play, x - w / 2, x + w / 2), x)
        u_log[:, k] = u_new
        u_held = u_new
    return LogArrays(name, rate, ref, pos_log, u_log, 1, "p" if feedforward == 0 else "unknown", KP)


def aff_mask(affected):
    return np.array([c + 1 in affected for c in range(6)])


def effect_on_command(effect, params, cmd, affected, dt, state):
    mask = aff_mask(affected)
    out = cmd.copy()
    if effect == "deadband":
        lo, hi = params["neg_v"], params["pos_v"]
        db = np.where(cmd > hi, cmd - hi, np.where(cmd < -lo, cmd + lo, 0.0))
        out = np.where(mask, db, cmd)
    elif effect == "saturation":
        out = np.where(mask, np.minimum(cmd, params["limit_v"]), cmd)
    elif effect == "valve_dynamics":
        spool, spool_v = state
        wv, zv = params["wn_rad_s"], params["zeta"]
        acc = wv * wv * (cmd - spool) - 2 * zv * wv * spool_v
        spool_v += dt * acc
        spool += dt * spool_v
        out = np.where(mask, spool, cmd)
    return out


def plant_effect(effect, params, acc, v, c, pres, dt, wn, zeta, cmd):
    if effect == "friction":
        fc, fs, vs = params["coulomb"], params["static"], params["stribeck_v"]
        level = fc + (fs - fc) * np.exp(-(v[c] / vs) ** 2)
        if abs(v[c]) < 1e-4 and abs(acc) < fs:
            v[c] = 0.0
            return 0.0
        return acc - level * np.sign(v[c] if abs(v[c]) > 1e-4 else acc)
    if effect == "load_bias":
        return acc + params["acc"]
    if effect == "compressibility":
        tau = params["tau_s"]
        pres[c] += dt / tau * (acc - pres[c])
        return pres[c]
    return acc
