"""Identification report: report.html with PNG figures like the paper's Figs. 4-10 and the table of estimates."""
from __future__ import annotations

import html
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402
import numpy as np  # noqa: E402

from identification.estimate import CylinderEstimate  # noqa: E402
from identification.paper_fit import model_pulse, second_order  # noqa: E402
from rig.cylinder import simulate_p_loop  # noqa: E402


PANEL_IN = (5.2, 3.4)  # width, height of one cylinder's panel, inches
# fixed margins, inches (a constrained layout took half of a report's drawing time): room for the tick labels and
# the axis labels of a panel and of its twin axis on the right, the panel's title and the figure's
MARGIN_IN = {"left": 0.7, "right": 0.7, "bottom": 0.55, "top": 0.6}
GAP_IN = {"across": 1.45, "down": 0.85}


def _grid(count: int, title: str):
    cols = min(count, 3)
    rows = int(np.ceil(count / cols))
    width, height = PANEL_IN[0] * cols, PANEL_IN[1] * rows
    panel_w = (width - MARGIN_IN["left"] - MARGIN_IN["right"] - (cols - 1) * GAP_IN["across"]) / cols
    panel_h = (height - MARGIN_IN["bottom"] - MARGIN_IN["top"] - (rows - 1) * GAP_IN["down"]) / rows
    fig, axes = plt.subplots(rows, cols, figsize=(width, height), squeeze=False, gridspec_kw={
        "left": MARGIN_IN["left"] / width, "right": 1 - MARGIN_IN["right"] / width,
        "bottom": MARGIN_IN["bottom"] / height, "top": 1 - MARGIN_IN["top"] / height,
        "wspace": GAP_IN["across"] / panel_w, "hspace": GAP_IN["down"] / panel_h})
    fig.suptitle(title, y=1 - 0.15 / height, va="top")
    for ax in axes.ravel()[count:]:
        ax.set_visible(False)
    return fig, axes.ravel()


def _save(fig, out: Path, name: str) -> str:
    fig.savefig(out / name, dpi=90)
    plt.close(fig)
    return name


def fig_response(est, ref, pos, t, out: Path) -> str:
    """Fig. 4: the reference (test signal) and the measured response over the analysed period."""
    fig, axes = _grid(len(est), "Fig. 4: response to the test signal (analysed period)")
    for ax, e in zip(axes, est):
        w = e.window_rows
        c = e.cylinder
        ax.plot(t[w], ref[c][w] * 1e3, lw=0.7, label="reference")
        ax.plot(t[w], pos[c][w] * 1e3, lw=0.7, label="measured")
        ax.set(title=f"cylinder {c}", xlabel="t (s)", ylabel="stroke (mm)")
        ax.legend(fontsize=7)
    return _save(fig, out, "fig04_response.png")


def fig_pulses(est, direction: str, out: Path, number: int) -> str:
    """Figs. 5-6: pulse response of one direction after pre-processing and compression, with the fitted model's."""
    fig, axes = _grid(len(est), f"Fig. {number}: pulse response, {direction} (pre-processor + compression)")
    for ax, e in zip(axes, est):
        pulse = getattr(e.paper, f"pulse_{direction}")
        fit = getattr(e.paper, direction)
        keep = pulse.window_samples
        tt = pulse.t[:keep]
        ax.plot(tt, pulse.h[:keep], lw=0.9, label="measured")
        model = model_pulse(pulse, fit.wn, fit.zeta)
        scale = float(np.dot(model, pulse.h) / max(np.dot(model, model), 1e-300))
        ax.plot(tt, scale * model[:keep], "--", lw=0.9, label=f"paper fit ({fit.wn:.2f}, {fit.zeta:.3f}), scaled")
        ax.set(title=f"cylinder {e.cylinder}", xlabel="t (s)", ylabel="pulse response", xlim=(0, min(3.0, tt[-1])))
        ax.legend(fontsize=7)
    return _save(fig, out, f"fig0{number}_pulse_{direction}.png")


def fig_bode(est, direction: str, out: Path, number: int) -> str:
    """Figs. 7-8: Bode plot from the pulse response vs the paper fit and the reported estimate (Eq. 20)."""
    fig, axes = _grid(len(est), f"Fig. {number}: Bode plot, {direction}")
    for ax, e in zip(axes, est):
        pulse = getattr(e.paper, f"pulse_{direction}")
        fit = getattr(e.paper, direction)
        chosen = getattr(e, direction)
        use = pulse.excited & (pulse.freqs_hz <= 8.0)
        f = pulse.freqs_hz[use]
        measured = pulse.windowed_response()[use] / fit.gain
        ax.semilogx(f, 20 * np.log10(np.abs(measured)), lw=0.9, label="from pulse response (gain-normalised)")
        ax.semilogx(f, 20 * np.log10(np.abs(second_order(f, fit.wn, fit.zeta))), ":", lw=1.2, label="paper fit")
        ax.semilogx(f, 20 * np.log10(np.abs(second_order(f, chosen.wn, chosen.zeta))), "--", lw=1.0, label=f"{e.method} estimate")
        ax.set(title=f"cylinder {e.cylinder}", xlabel="f (Hz)", ylabel="magnitude (dB)", ylim=(-40, 10))
        phase_ax = ax.twinx()
        phase_ax.semilogx(f, np.degrees(np.unwrap(np.angle(measured))), lw=0.5, color="gray")
        phase_ax.set_ylabel("phase (deg, grey)")
        plain_frequency_ticks(ax, f)  # after the twin's semilogx, which resets the shared axis' formatters
        ax.legend(fontsize=7, loc="lower left")
    return _save(fig, out, f"fig0{number}_bode_{direction}.png")


BODE_TICKS_HZ = (0.1, 0.2, 0.3, 0.5, 1, 2, 3, 5, 8)


def plain_frequency_ticks(ax, freqs_hz: np.ndarray) -> None:
    """Frequencies as plain numbers on a log axis (matplotlib labels its minor ticks 3x10^-1, 4x10^-1, ... over each
    other); only ticks inside the plotted range, which set_xticks would otherwise widen."""
    ticks = [f for f in BODE_TICKS_HZ if freqs_hz.min() <= f <= freqs_hz.max()] if freqs_hz.size else []
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xticks(ticks, labels=[f"{f:g}" for f in ticks])


def timing_paragraph(timing: dict | None) -> str:
    """The command timing used, where it came from, and both conventions' fit RMS (identification.json's timing)."""
    if not timing:
        return ""
    rms = ", ".join(f"d = {d}: {1e6 * v:.3g} um" for d, v in timing["fit_rms_m_by_delay"].items())  # sub-um on a coupled platform
    loud = timing["source"] == "stated, contradicted by the data"
    text = (f"Command timing: {timing['command_delay_ticks']} tick(s), <b>{html.escape(timing['source'])}</b> "
            f"(nominal fit RMS {rms}).")
    if timing["excess_delay_s"] > 0:
        text += (f" The nominal model fits best with {1e3 * timing['excess_delay_s']:.1f} ms more delay: a delay of the "
                 "rig, or a lag the second-order model lacks (spool, oil); <code>platformd diagnose</code> tells which.")
    return f"<p style='color:#b00'>{text}</p>" if loud else f"<p>{text}</p>"


def coupling_paragraph(coupling: dict | None, timing: dict | None = None) -> str:
    """The coupling the legs show (identification.json's coupling) and what it means for the estimates; red when
    the legs pull on each other, or when legs moving alike leave the timing in doubt."""
    from identification.coupling_caveat import is_platform, timing_doubt

    if not coupling:
        return ""
    said = coupling.get("estimates_note") or coupling.get("note", "")  # the estimates' note names the coupling's strength
    text = f"Leg coupling: <b>{html.escape(coupling['source'])}</b>, scale {coupling['scale']:g}"
    text += f". {html.escape(said[0].upper() + said[1:])}." if said else "."
    loud = is_platform(coupling) or (coupling["source"] == "assumed" and timing_doubt(timing))
    return f"<p style='color:#b00'>{text}</p>" if loud else f"<p>{text}</p>"


def model_response(e: CylinderEstimate, pos, params, kp, delay) -> tuple[slice, np.ndarray]:
    """The sampled-loop response of parameters (wn_e, zeta_e, wn_r, zeta_r, g_e, g_r) over the estimate's span,
    driven as the estimator drives it (the logged commands with the P law's correction, or the reference)."""
    span = e.span
    y0 = np.array([pos[e.cylinder][span][0]])
    u_before = None if e.span_u_before is None else e.span_u_before[None, :]
    y = simulate_p_loop(e.span_input[None, :], np.asarray(params, float)[None, :], kp, e.span_steps, delay, y0, u_before)[0]
    return span, y


def fig_model(est, ref, pos, t, kp, dt, delay, out: Path, which: str) -> str:
    """Fig. 9 (reported model) or Fig. 10 (plain SCM model): model response vs measured."""
    number, title = (9, "identified model") if which == "model" else (10, "plain SCM model (one model, both directions)")
    fig, axes = _grid(len(est), f"Fig. {number}: response of the {title} vs measured")
    for ax, e in zip(axes, est):
        if which == "model":
            params = [e.expansion.wn, e.expansion.zeta, e.retraction.wn, e.retraction.zeta, *e.bias_m_per_s2]
        else:
            whole = e.paper.whole
            params = [whole.wn, whole.zeta, whole.wn, whole.zeta, 0.0, 0.0]
        span, y = model_response(e, pos, params, kp, delay)
        w = e.window_rows
        sel = slice(w.start - span.start, w.stop - span.start)
        measured = pos[e.cylinder][w]
        rms = float(np.sqrt(np.mean((y[sel] - measured) ** 2)))
        ax.plot(t[w], measured * 1e3, lw=0.7, label="measured")
        ax.plot(t[w], y[sel] * 1e3, lw=0.7, label=f"model (RMS error {rms * 1e3:.3f} mm)")
        ax.set(title=f"cylinder {e.cylinder}", xlabel="t (s)", ylabel="stroke (mm)")
        ax.legend(fontsize=7, loc="upper right")
        err_ax = ax.twinx()
        err_ax.plot(t[w], (measured - y[sel]) * 1e3, lw=0.4, color="gray")
        err_ax.set_ylabel("measured - model (mm, grey)")
    return _save(fig, out, f"fig{number:02d}_{which}_response.png")


def estimates_table(doc: dict) -> str:
    def cell(v, fmt):
        return "-" if v is None else format(v, fmt)
    rows = []
    for c in doc["cylinders"]:
        for d in ("expansion", "retraction"):
            e = c[d]
            rows.append(f"<tr><td>{c['cylinder']}</td><td>{d}</td><td>{e['wn']:.3f} &plusmn; {cell(e['wn_std'], '.3f')}</td>"
                        f"<td>{e['zeta']:.4f} &plusmn; {cell(e['zeta_std'], '.4f')}</td><td>{e['M_TL']:.1f}</td>"
                        f"<td>{e['C_TL']:.1f}</td><td>{c['fit_rms_m'] * 1e3:.4f}</td></tr>")
    head = "<tr><th>cyl</th><th>direction</th><th>&omega;<sub>n</sub> (rad/s)</th><th>&zeta;</th><th>M<sub>TL</sub> (kg)</th><th>C<sub>TL</sub> (kg/s)</th><th>fit RMS (mm)</th></tr>"
    return f"<table border=1 cellspacing=0 cellpadding=3>{head}{''.join(rows)}</table>"


def comparison_table(est: list[CylinderEstimate]) -> str:
    rows = []
    for e in est:
        p = e.paper
        rows.append(f"<tr><td>{e.cylinder}</td><td>{p.expansion.wn:.2f}, {p.expansion.zeta:.3f}</td><td>{p.retraction.wn:.2f}, {p.retraction.zeta:.3f}</td>"
                    f"<td>{p.whole.wn:.2f}, {p.whole.zeta:.3f}</td><td>{e.expansion.wn:.2f}, {e.expansion.zeta:.3f}</td>"
                    f"<td>{e.retraction.wn:.2f}, {e.retraction.zeta:.3f}</td>"
                    f"<td>{e.bias_m_per_s2[0]:+.3f}, {e.bias_m_per_s2[1]:+.3f}</td></tr>")
    head = ("<tr><th>cyl</th><th>paper: expansion</th><th>paper: retraction</th><th>plain SCM</th>"
            f"<th>{html.escape(est[0].method)}: expansion</th><th>{html.escape(est[0].method)}: retraction</th>"
            "<th>bias g<sub>e</sub>, g<sub>r</sub> (m/s&sup2;; load + Coulomb friction)</th></tr>")
    return f"<table border=1 cellspacing=0 cellpadding=3>{head}{''.join(rows)}</table>"


def write_report(out: Path, doc: dict, est: list[CylinderEstimate], t, ref: dict, pos: dict, kp: float, dt: float,
                 delay: int, source: str) -> Path:
    """Write the PNGs and report.html into out; ref/pos map cylinder -> full-record arrays."""
    out.mkdir(parents=True, exist_ok=True)
    figures = [fig_response(est, ref, pos, t, out), fig_pulses(est, "expansion", out, 5), fig_pulses(est, "retraction", out, 6),
               fig_bode(est, "expansion", out, 7), fig_bode(est, "retraction", out, 8),
               fig_model(est, ref, pos, t, kp, dt, delay, out, "model"), fig_model(est, ref, pos, t, kp, dt, delay, out, "scm")]
    lay = est[0].layout
    body = [
        "<html><head><meta charset='utf-8'><title>platformd identification</title></head><body>",
        "<h1>Identification report</h1>",
        f"<p>Source: {html.escape(source)}. Method reported: <b>{html.escape(doc['method'])}</b>; Kp = {kp:g} V/m; "
        f"command delay {delay} tick(s) at {1 / dt:g} Hz. Test signal: period {lay.period} samples, "
        f"{lay.periods} period(s) from sample {lay.start} ({'found from the reference' if lay.detected else 'stated by the log'}); "
        "the last period is analysed by the paper's pipeline, the output-error fit scores every period after the first.</p>",
        timing_paragraph(doc.get("timing")),
        coupling_paragraph(doc.get("coupling"), doc.get("timing")),
        "<h2>Estimates (Eq. 19 closed loop; M<sub>TL</sub>, C<sub>TL</sub> by Eq. 21)</h2>", estimates_table(doc),
        "<h2>All methods (&omega;<sub>n</sub>, &zeta;)</h2>", comparison_table(est),
        "<p>The paper's method and plain SCM fit Eq. (20) to the reference-to-position response and ignore the loop's "
        "sampling and one-tick command delay, which lowers their &omega;<sub>n</sub> and &zeta;; the output-error "
        "estimator models the sampled loop and returns the plant's values.</p>",
    ]
    body += [f"<h3>{html.escape(name)}</h3><img src='{name}' style='max-width:100%'>" for name in figures]
    body.append("</body></html>")
    path = out / "report.html"
    path.write_text("\n".join(body), encoding="utf-8")
    return path
