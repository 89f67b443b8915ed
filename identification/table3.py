"""Table 3 check of a plant: per cylinder, P-loop steps up and down (docs/timing.md loop), fitted by the
identification's output-error fitter (identification.oe) with the one-tick command delay and ZOH, giving (wn, zeta) per direction.

    python -m identification.table3 [--config FILE] [--cylinders 1,2] [--one-at-a-time] [--plot steps.png] [--json]

The fit models the loop exactly as it ran (u_k = Kp (ref_k - pos_k) applied over [t_{k+1}, t_{k+2})), so
the (wn, zeta) it returns describe the delay-free Eq. (19) closed loop, i.e. the plant's M_TL, C_TL, K Ksv.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from identification.oe import OeProblem, fit_shared
from rig import cylinder
from rig.config import RigConfig, load_config

STEP_M = 0.02
HOLD_S = 0.2
RESPONSE_S = 1.5


def p_loop_step(plant, cylinders, step_m: float, kp: float, rate_hz: float, hold_s: float = HOLD_S,
                response_s: float = RESPONSE_S) -> tuple[np.ndarray, np.ndarray]:
    """Reference and measured stroke (both (n, 6)) with the listed cylinders stepped by step_m, the others holding.

    Loop of docs/timing.md: tick k samples pos_k, applies u_{k-1}, computes u_k = Kp (ref_k - pos_k).
    """
    plant.reset()
    n_hold, n = int(round(hold_s * rate_hz)), int(round((hold_s + response_s) * rate_hz))
    dt = 1.0 / rate_hz
    start = plant.true_stroke_m()
    ref = np.tile(start, (n, 1))
    ref[n_hold:, list(cylinders)] += step_m
    cal = plant.cal
    pos = np.empty((n, 6))
    u_prev = cal.volts_to_counts(np.zeros(6))
    for k in range(n):
        pos[k] = cal.counts_to_m(plant.adc_counts())
        plant.set_dac_counts(u_prev)
        u_prev = cal.volts_to_counts(kp * (ref[k] - pos[k]))
        plant.advance(dt)
    return ref, pos


def step_problem(records, kp: float, dt: float) -> OeProblem:
    """The step records [(ref, pos), ...] as one output-error problem: each starts at rest with no command pending."""
    ref = np.array([r for r, _ in records], float)
    pos = np.array([p for _, p in records], float)
    return OeProblem(ref, pos, np.zeros((len(records), 1)), kp, dt, 1, 0)


def fit_directions(records, kp: float, dt: float, start=(15.0, 0.7, 13.0, 0.8)) -> dict:
    """(wn, zeta) per direction from [(ref, pos), ...] by identification.oe's fit of the loop with one tick of delay.

    The records share (wn, zeta); each also gets a constant acceleration bias: the change of the legs'
    gravity load with the pose (part of Psi, Eqs. 17-18) would otherwise leak into wn and zeta.
    """
    params, _, _, rms, _ = fit_shared(step_problem(records, kp, dt), np.r_[start, 0.0, 0.0], max_evaluations=100,
                                      bias_per_record=True)
    wn_e, zeta_e, wn_r, zeta_r = (float(v) for v in params[:4])
    return {"expansion": {"wn": wn_e, "zeta": zeta_e}, "retraction": {"wn": wn_r, "zeta": zeta_r}, "rms_m": rms,
            "bias_m_per_s2": [-float(g) for g in params[4:]]}


def identify_table3(cfg: RigConfig, plant_factory, cylinders=range(6), step_m: float = STEP_M, together: bool = True) -> list[dict]:
    """Fitted (wn, zeta) per cylinder and direction of the plant built by plant_factory().

    together=True steps all six cylinders at once (as an identify run plays the test signal on all of
    them: a heave about home) and fits the listed ones; False steps each listed cylinder alone while the
    others hold (the platform coupling shows).
    """
    kp, rate = cfg.controller.kp_v_per_m, cfg.controller.rate_hz
    plant = plant_factory()
    cylinders = list(cylinders)
    if together:  # all six step (a heave); the listed ones are fitted
        up, down = (p_loop_step(plant, range(6), s, kp, rate) for s in (+step_m, -step_m))
    out = []
    for c in cylinders:
        if not together:
            up, down = (p_loop_step(plant, [c], s, kp, rate) for s in (+step_m, -step_m))
        records = [(up[0][:, c], up[1][:, c]), (down[0][:, c], down[1][:, c])]
        row = fit_directions(records, kp, 1.0 / rate)
        row["records"] = records
        row["cylinder"] = c + 1
        out.append(row)
        print(f"cylinder {c + 1}: expansion wn {row['expansion']['wn']:.2f} zeta {row['expansion']['zeta']:.3f}   "
              f"retraction wn {row['retraction']['wn']:.2f} zeta {row['retraction']['zeta']:.3f}   rms {row['rms_m'] * 1e3:.3f} mm",
              file=sys.stderr)
    return out


def plot_steps(rows: list[dict], kp: float, rate_hz: float, path: str) -> None:
    """PNG: each cylinder's measured P-loop steps, the fitted model and the Table 3 model (same delayed loop)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    targets = cylinder.table3_wn_zeta()
    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 2.2 * len(rows)), squeeze=False, sharex=True)
    for r, row in enumerate(rows):
        paper = wn_zeta_row(targets[row["cylinder"] - 1]) + [0.0, 0.0]
        for j, (ref, pos) in enumerate(row["records"]):
            t = np.arange(len(pos)) / rate_hz
            fitted = wn_zeta_row(row) + [-row["bias_m_per_s2"][j]] * 2
            fit, paper_model = cylinder.simulate_p_loop(ref, [fitted, paper], kp, 1.0 / rate_hz, 1, [pos[0]] * 2, np.zeros((2, 1)))
            ax = axes[r, j]
            ax.plot(t, 1e3 * ref, color="0.6", lw=0.8, label="reference")
            ax.plot(t, 1e3 * pos, ".", ms=2.5, label="plant (ADC)")
            ax.plot(t, 1e3 * fit, lw=1.0, label="fit")
            ax.plot(t, 1e3 * paper_model, "--", lw=1.0, label="Table 3 model")
            d = ("expansion", "retraction")[j]
            ax.set_title(f"cylinder {row['cylinder']} {d}: wn {row[d]['wn']:.2f} zeta {row[d]['zeta']:.3f}", fontsize=8)
            ax.set_ylabel("stroke (mm)", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def wn_zeta_row(row: dict) -> list[float]:
    """[wn_e, zeta_e, wn_r, zeta_r] of a {'expansion': {'wn', 'zeta'}, 'retraction': ...} row."""
    return [row[d][k] for d in cylinder.DIRECTIONS for k in ("wn", "zeta")]


def calibrate(cfg: RigConfig, iterations: int = 4) -> dict:
    """Rod masses and damping per cylinder/direction that make identify_table3 return Table 3 (fixed-point iteration).

    Per direction the fitted (wn, zeta) give an effective mass and damping (Eq. 21 with the plant's K Ksv);
    the rod mass moves by the mean mass error of both directions (one mass per cylinder), the rod damping
    of each direction by its damping error.
    """
    from rig.config import config_from_dict, merge_tables
    from sim_backend.plant import Plant, derived_hydraulics

    kp = cfg.controller.kp_v_per_m
    gains = derived_hydraulics(cfg.sim.hydraulics)
    k = {d: gains[f"k_ksv_{d}_n_per_v"] for d in ("expansion", "retraction")}
    hyd = cfg.sim.hydraulics
    mass = np.array(hyd.rod_mass_kg, float)
    damp = {"expansion": np.array(hyd.rod_damping_expansion_n_s_per_m, float), "retraction": np.array(hyd.rod_damping_retraction_n_s_per_m, float)}
    targets = cylinder.table3_wn_zeta()
    for it in range(iterations):
        patch = {"sim": {"hydraulics": {"rod_mass_kg": mass.tolist(), "rod_damping_expansion_n_s_per_m": damp["expansion"].tolist(),
                                        "rod_damping_retraction_n_s_per_m": damp["retraction"].tolist()}}}
        trial = config_from_dict(merge_tables(cfg.model_dump(), patch), "<calibration>")
        print(f"iteration {it + 1}", file=sys.stderr)
        rows = identify_table3(trial, lambda: Plant(trial))
        for c, (row, tgt) in enumerate(zip(rows, targets)):
            dm = []
            for d in cylinder.DIRECTIONS:
                m_fit, c_fit = cylinder.eq21(row[d]["wn"], row[d]["zeta"], kp, k[d])
                m_tgt, c_tgt = cylinder.eq21(tgt[d]["wn"], tgt[d]["zeta"], kp, k[d])
                dm.append(m_tgt - m_fit)
                damp[d][c] += c_tgt - c_fit
            mass[c] = max(0.0, mass[c] + float(np.mean(dm)))
    return {"rod_mass_kg": mass.round(1).tolist(), "rod_damping_expansion_n_s_per_m": damp["expansion"].round(1).tolist(),
            "rod_damping_retraction_n_s_per_m": damp["retraction"].round(1).tolist()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="rig.toml (default: built-in defaults)")
    parser.add_argument("--cylinders", default="1,2,3,4,5,6")
    parser.add_argument("--one-at-a-time", action="store_true", help="step each cylinder alone (others hold)")
    parser.add_argument("--calibrate", type=int, metavar="N", help="run N calibration iterations and print the rod parameters")
    parser.add_argument("--plot", metavar="PNG", help="write the step responses and fits as a figure")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    from sim_backend.plant import Plant

    cfg = load_config(args.config) if args.config else RigConfig()
    if args.calibrate:
        print(json.dumps(calibrate(cfg, args.calibrate)))
        return 0
    cylinders = [int(c) - 1 for c in args.cylinders.split(",")]
    rows = identify_table3(cfg, lambda: Plant(cfg), cylinders, together=not args.one_at_a_time)
    if args.plot:
        plot_steps(rows, cfg.controller.kp_v_per_m, cfg.controller.rate_hz, args.plot)
        print(f"wrote {args.plot}", file=sys.stderr)
    if args.json:
        print(json.dumps([{k: v for k, v in row.items() if k != "records"} for row in rows]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
