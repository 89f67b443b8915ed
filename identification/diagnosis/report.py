"""Write diagnosis.json, sim_patch.toml and report.html (+ PNG figures) into the output directory."""
from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from identification.diagnosis.engine import Diagnosis
from identification.diagnosis.model import CANDIDATES, simulate
from identification.diagnosis.patch import patch_dict, to_toml
from identification.timing import fits_text

AMBIGUOUS = {
    frozenset(("delay", "valve_dynamics")): "a valve-command sine sweep up to the Nyquist rate with the rod held by a "
    "stiff P loop: a delay shifts phase linearly with frequency at constant magnitude, a valve lag also rolls the magnitude off",
    frozenset(("deadband", "friction")): "slow open-loop ramps of the valve command from 0 V at two payloads: a dead-band "
    "starts motion at the same command whatever the load and direction, friction at a command that moves with the load and "
    "with a breakaway jump",
    frozenset(("delay", "compressibility")): "a step of the valve command: a delay moves nothing for T then responds as "
    "nominal, oil compressibility responds at once but softer, with a pressure rise before the motion",
    frozenset(("valve_dynamics", "compressibility")): "the same valve-command step at two payload masses: the valve lag "
    "does not depend on the load, the pressure lag of compressibility grows with the moving mass and oil volume",
    frozenset(("backlash", "friction")): "reversals at very low speed with a second position sensor on the rod: play "
    "shows as sensor lag at each reversal, friction as a stop of the rod itself",
}


def ambiguity(diag: Diagnosis) -> dict | None:
    """The runner-up when it fits nearly as well as the winner, with the experiment that separates them."""
    if diag.effect not in CANDIDATES or len(diag.ranking) < 2:
        return None
    first, second = diag.ranking[0], diag.ranking[1]
    close_score = second["score"] > 0.8 * first["score"]
    close_holdout = second["holdout_gap_after_rms_m"] < 1.1 * first["holdout_gap_after_rms_m"]
    if not (close_score or close_holdout):
        return None
    pair = frozenset((first["effect"], second["effect"]))
    return {"with": second["effect"], "weight": second["weight"],
            "experiment": AMBIGUOUS.get(pair, "a run that excites the regime where the two models differ most")}


def write_outputs(diag: Diagnosis, out_dir: str | Path, k_ksv=(878.8, 630.3)) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"json": out / "diagnosis.json", "patch": out / "sim_patch.toml", "html": out / "report.html"}
    paths["json"].write_text(json.dumps(to_plain(diag.summary), indent=2) + "\n")
    paths["patch"].write_text(patch_text(diag, k_ksv))
    details = {"ambiguity": ambiguity(diag), "segments": diag.segments, "regime_ratios": diag.regime_ratios,
               "direction_rule": diag.windows_fit.direction_rule, "notes": diag.notes, "timings_s": diag.timings,
               "fit_gap_rms_m": diag.fit_gap.tolist(), "noise_floor_per_cylinder_m": diag.floor_holdout.tolist(),
               "measurement_sigma_m": diag.sigma.tolist(), "scores": {r["effect"]: r["score"] for r in diag.ranking}}
    (out / "diagnosis_details.json").write_text(json.dumps(to_plain(details), indent=2) + "\n")
    figures = write_figures(diag, out)
    paths["html"].write_text(html_report(diag, details, figures))
    return paths


def patch_text(diag: Diagnosis, k_ksv) -> str:
    fitted = diag.fits.get(diag.effect)
    rows = fitted.theta[diag.located_mask] if fitted is not None else np.zeros((0, 4))
    patch = patch_dict(diag.effect, diag.cylinders, rows, k_ksv)
    header = (f"platformd diagnose: effect {diag.effect}, cylinders {diag.cylinders}\n"
              "merge onto the sim config (rig.config.merge_tables) to reproduce the measured behaviour")
    if not patch:
        header += "\nno effect chosen: nothing to patch"
    return to_toml(patch, header)


def to_plain(value):
    if isinstance(value, dict):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_figures(diag: Diagnosis, out: Path) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = [("residual_by_cylinder.png", "Held-out gap of the nominal model by cylinder and direction, with each noise floor"),
               ("spectra.png", "Residual spectra (10-step-ahead prediction error) before and after the chosen effect"),
               ("holdout_overlay.png", "Held-out run: measured minus model (nominal and patched) over restarted windows"),
               ("ranking.png", "Held-out gap after adding each candidate (located cylinders)")]
    plot_residuals(diag, plt, out / figures[0][0])
    plot_spectra(diag, plt, out / figures[1][0])
    plot_overlay(diag, plt, out / figures[2][0])
    plot_ranking(diag, plt, out / figures[3][0])
    return figures


def plot_residuals(diag, plt, path):
    rows = diag.per_cylinder
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.bar(x - 0.2, [1e6 * r["expansion_rms_m"] for r in rows], 0.4, label="expansion")
    ax.bar(x + 0.2, [1e6 * r["retraction_rms_m"] for r in rows], 0.4, label="retraction")
    ax.scatter(x, 1e6 * diag.floor_holdout, color="k", marker="_", s=400, label="noise floor", zorder=3)
    ax.set_xticks(x, [f"cyl {r['cylinder']}" for r in rows])
    ax.set_ylabel("RMS gap, um")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_spectra(diag, plt, path):
    f, p_before, p_after = diag.spectra
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.semilogy(f, p_before, label="nominal (refit)")
    ax.semilogy(f, p_after, label=f"with {diag.effect}" if diag.effect in CANDIDATES else "same model")
    lo, hi = diag.location.get("band_hz", [0, 0])
    if hi > lo:
        ax.axvspan(lo, hi, color="orange", alpha=0.2, label="gap band")
    ax.set_xlabel("frequency, Hz")
    ax.set_ylabel("PSD, m^2/Hz")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_overlay(diag, plt, path):
    ws = diag.windows_holdout
    picks = np.flatnonzero(diag.located_mask)[:3] if diag.located_mask.any() else np.arange(min(2, ws.n_cyl))
    fitted = diag.fits.get(diag.effect)
    before = simulate(ws, diag.nominal_theta, None)
    after = simulate(diag.held_windows(diag.effect), fitted.theta, fitted.candidate) if fitted else before
    stride = int(ws.index[1, 0] - ws.index[0, 0]) if ws.index.shape[0] > 1 else ws.horizon
    step = max(1, ws.horizon // max(1, stride))
    chosen = np.arange(0, min(ws.index.shape[0], 25 * step), step)  # non-overlapping windows, about 10 s
    fig, axes = plt.subplots(len(picks), 1, figsize=(8, 2.6 * len(picks)), squeeze=False)
    for ax, c in zip(axes[:, 0], picks):
        for m in chosen:
            t = (ws.index[m] + 1 - ws.segment_start[ws.index[m]]) * ws.dt
            ax.plot(t, 1e6 * (ws.y[c, m] - before[c, m]), "C0", lw=1, label="nominal" if m == 0 else None)
            ax.plot(t, 1e6 * (ws.y[c, m] - after[c, m]), "C1", lw=1, label=f"with {diag.effect}" if m == 0 and fitted else None)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"cyl {diag.cylinder_ids[c]}: measured - model, um", fontsize=8)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel(f"time in {diag.holdout_name}, s (windows of {ws.horizon} ticks from measured states)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_ranking(diag, plt, path):
    names = [r["effect"] for r in diag.ranking]
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.barh(names[::-1], [1e6 * r["holdout_gap_after_rms_m"] for r in diag.ranking][::-1])
    ax.axvline(1e6 * diag.summary["gap_before_rms_m"], color="k", ls="--", label="nominal")
    ax.axvline(1e6 * diag.summary["noise_floor_rms_m"], color="g", ls=":", label="noise floor")
    ax.set_xlabel("held-out RMS gap, um")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def own_fit_sentence(name: str, own) -> str:
    """What a candidate fitted with a coupling of its own (engine.own_row_fits) was fitted with, for the page."""
    if own.rebuilt is not None:
        return (f"<p>The {html.escape(name)} candidate was fitted with the rods of cylinders {own.cylinders} rebuilt from their "
                "readings at its widths and the coupling re-estimated from them (the play corrupts every leg's pull as "
                "read; docs/diagnosis.md).</p>")
    return (f"<p>The {html.escape(name)} candidate was fitted beside coupling rows of its own for cylinders {own.cylinders}, "
            "re-estimated from the fit logs under its law (the estimate's own law cannot hold it; docs/diagnosis.md).</p>")


def structure_section(summary: dict) -> list[str]:
    """The timing and coupling the diagnosis ran on, and the verdict under the runner-up timing when it was close."""
    e = html.escape
    timing, coupling = summary.get("timing"), summary.get("coupling")
    if timing is None and coupling is None:
        return []
    parts = ["<h2>Structure the diagnosis ran on</h2>"]
    if timing is not None:
        fits = fits_text(timing["fit_rms_m_by_delay"]) or "not checked"
        parts.append(f"<p>Command timing: the command acts <b>{timing['command_delay_ticks']} tick(s)</b> after its sample, "
                     f"{e(timing['source'])} (fit RMS {e(fits)}; delay beyond the convention "
                     f"{1e3 * timing['excess_delay_s']:.1f} ms).</p>")
    if coupling is not None:
        payload = "" if coupling.get("payload_kg") is None else f", payload {coupling['payload_kg']:g} kg"
        parts.append(f"<p>Leg coupling: scale <b>{coupling['scale']:g}</b>{payload}, {e(coupling['source'])}: "
                     f"{e(coupling.get('note', ''))}.</p>")
    runner_up = summary.get("runner_up_structure")
    if runner_up is not None:
        parts.append(f"<p><b>Near tie of the timing conventions:</b> {e(runner_up['note'])}.</p>")
    return parts


def html_report(diag: Diagnosis, details: dict, figures) -> str:
    s = diag.summary
    loc = s["location"]
    e = html.escape
    amb = details["ambiguity"]
    parts = ["<html><head><meta charset='utf-8'><title>platformd diagnosis</title>"
             "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto}td,th{padding:2px 8px;text-align:right}"
             "th{background:#eee}</style></head><body>",
             f"<h1>Sim-to-real gap: <code>{e(s['effect'])}</code></h1>",
             f"<p>Cylinders {loc['cylinders']}, direction {e(loc['direction'])}, band {loc['band_hz'][0]:.2f}-"
             f"{loc['band_hz'][1]:.2f} Hz, regime <b>{e(loc['regime'])}</b>.</p>",
             f"<p>Held-out data: {e(s['holdout'])}. Gap (RMS of measured minus model over {diag.windows_holdout.horizon}-tick "
             f"windows restarted from measured states, located cylinders): before {1e6 * s['gap_before_rms_m']:.1f} um, "
             f"after {1e6 * s['gap_after_rms_m']:.1f} um, shrink {s['shrink_pct']:.1f}% "
             f"(noise floor {1e6 * s['noise_floor_rms_m']:.1f} um).</p>"]
    if diag.holdout_is_split:
        parts.append("<p><b>No --holdout log was given: the held-out data is the last 30% of the run log (a time split).</b></p>")
    parts += structure_section(s)
    parts += [own_fit_sentence(name, own) for name, own in diag.own_rows.items()]
    skipped = [note for note in diag.notes if note.startswith("skipped:")]
    if skipped:  # what a short or unsuitable log could not give (also on stderr and in diagnosis_details.json)
        parts.append("<p><b>Not used:</b></p><ul>" + "".join(f"<li>{e(note)}</li>" for note in skipped) + "</ul>")
    if amb:
        parts.append(f"<p><b>Ambiguity:</b> {e(amb['with'])} fits nearly as well. Separating experiment: {e(amb['experiment'])}.</p>")
    parts.append("<h2>Ranking</h2><table><tr><th>effect</th><th>cylinders</th><th>parameters (per cylinder)</th>"
                 "<th>held-out gap after, um</th><th>shrink %</th><th>weight</th></tr>")
    for row in s["ranking"]:
        params = "; ".join(f"{k} = {', '.join(f'{v:.4g}' for v in vals)}" for k, vals in row["params"].items())
        parts.append(f"<tr><td>{e(row['effect'])}</td><td>{row['cylinders']}</td><td style='text-align:left'>{e(params)}</td>"
                     f"<td>{1e6 * row['holdout_gap_after_rms_m']:.1f}</td><td>{row['shrink_pct']:.1f}</td><td>{row['weight']:.3f}</td></tr>")
    parts.append("</table><h2>Per cylinder (held-out, nominal model)</h2><table><tr><th>cylinder</th><th>gap um</th>"
                 "<th>expansion um</th><th>retraction um</th><th>noise floor um</th><th>fit-data gap / floor</th></tr>")
    for i, row in enumerate(s["per_cylinder"]):
        parts.append(f"<tr><td>{row['cylinder']}</td><td>{1e6 * row['gap_rms_m']:.1f}</td><td>{1e6 * row['expansion_rms_m']:.1f}</td>"
                     f"<td>{1e6 * row['retraction_rms_m']:.1f}</td><td>{1e6 * diag.floor_holdout[i]:.1f}</td>"
                     f"<td>{diag.fit_gap[i] / diag.floor[i]:.2f}</td></tr>")
    parts.append("</table><h2>Where in time</h2><ul>")
    for seg in diag.segments:
        parts.append(f"<li>{e(seg['log'])} {seg['t_start_s']:.0f}-{seg['t_end_s']:.0f} s: {seg['share_pct']}% of the excess error</li>")
    parts.append("</ul>")
    for name, caption in figures:
        parts.append(f"<h3>{e(caption)}</h3><img src='{name}' alt='{e(caption)}'>")
    parts.append("<h2>Candidate forms</h2><ul>")
    for cand in CANDIDATES.values():
        parts.append(f"<li><code>{cand.name}</code>: {e(cand.form)}</li>")
    others = [note for note in diag.notes if note and not note.startswith("skipped:")]
    if others:
        parts.append("</ul><h2>Notes</h2><ul>" + "".join(f"<li>{e(note)}</li>" for note in others))
    parts.append(f"</ul><p>Direction rule of the nominal model: {e(details['direction_rule'])}. "
                 "See docs/diagnosis.md for the method and how to read this report.</p></body></html>")
    return "\n".join(parts)
