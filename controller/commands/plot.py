"""`platformd plot LOG [--out PNG]`: references, measured positions and tracking errors per cylinder (paper Figs. 14, 22-25)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from runlog.reader import LogError, RunLog, read_log
from runlog.schema import SEGMENTS

SEGMENT_SHADES = {SEGMENTS["approach"]: "#e8eef8", SEGMENTS["home"]: "#f4ece4"}


def add_arguments(parser) -> None:
    parser.add_argument("log", metavar="LOG", help="run log file, directory (its newest log) or CSV")
    parser.add_argument("--out", metavar="PNG", help="figure file; its suffix picks the format (.png, .pdf, .svg, ... "
                        "as matplotlib supports; default: beside the log, same name, .png)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing figure file")


def run(args) -> int:
    from controller.commands.common import check_output_file

    log = read_log(args.log)
    out = Path(args.out) if args.out else log.path.with_suffix(".png")
    check_output_file(out, "--out", inputs=[args.log, log.path], force=args.force, suffixes=figure_formats())
    print(f"plot: {plot_log(log, out)}")
    return 0


def figure_formats() -> set[str]:
    """File suffixes matplotlib can save a figure as (png, pdf, svg, ...)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return set(Figure().canvas.get_supported_filetypes())


def plot_log(log: RunLog, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cylinders = log.cylinders
    if not cylinders or log.n_ticks < 2:
        raise LogError(log.path, "nothing to plot: needs ref_i, pos_i, u_i of at least one cylinder and two ticks")
    identify = log.is_identification
    n_cols = 3
    error_rows = -(-len(cylinders) // n_cols)
    signal_rows = error_rows if identify else 0
    fig = plt.figure(figsize=(13, 3.2 * (1 + error_rows + signal_rows)), layout="constrained")
    grid = fig.add_gridspec(1 + error_rows + signal_rows, n_cols)
    _plot_tracking(log, fig.add_subplot(grid[0, :]), cylinders)
    for i, c in enumerate(cylinders):
        _plot_error(log, fig.add_subplot(grid[1 + i // n_cols, i % n_cols]), c)
    if identify:
        for i, c in enumerate(cylinders):
            _plot_signal_response(log, fig.add_subplot(grid[1 + error_rows + i // n_cols, i % n_cols]), c)
    fig.suptitle(_title(log))
    try:
        from controller.outputs import write_atomic

        write_atomic(out, lambda tmp: fig.savefig(tmp, dpi=110, format=out.suffix.lstrip(".").lower() or None))
    except OSError as exc:
        raise LogError(out, f"cannot write the figure ({exc.strerror})") from None
    finally:
        plt.close(fig)
    return out


def _title(log: RunLog) -> str:
    law = log.controller + (f" (Kp {log.kp_v_per_m:g} V/m)" if log.controller == "p" and log.kp_v_per_m else "")
    signal = f", signal {log.metadata['signal']}" if log.is_identification else ""
    return f"{log.path.name}: {log.n_ticks} ticks at {log.rate_hz:g} Hz, law {law}{signal}"


def _shade_segments(log: RunLog, ax) -> None:
    if not log.has("segment"):
        return
    segment, t = log.column("segment"), log.t
    for code, colour in SEGMENT_SHADES.items():
        inside = np.flatnonzero(segment == code)
        for run in np.split(inside, np.flatnonzero(np.diff(inside) > 1) + 1):
            if run.size:
                ax.axvspan(t[run[0]], t[run[-1]], color=colour, lw=0)


def _plot_tracking(log: RunLog, ax, cylinders) -> None:
    """Fig. 22: every cylinder's reference (dashed) and measured stroke position (solid)."""
    _shade_segments(log, ax)
    for c in cylinders:
        line, = ax.plot(log.t, 1000 * log.pos(c), lw=1.0, label=f"cylinder {c}")
        ax.plot(log.t, 1000 * log.ref(c), "--", lw=0.9, color=line.get_color())
    ax.set(xlabel="t (s)", ylabel="stroke position (mm)", title="reference (dashed) and measured (solid) positions")
    ax.legend(ncol=min(6, len(cylinders)), fontsize="small", loc="upper right")
    ax.grid(alpha=0.3)


def _main_rows(log: RunLog) -> np.ndarray:
    if log.has("segment") and np.any(log.column("segment") == SEGMENTS["main"]):
        return log.column("segment") == SEGMENTS["main"]
    return np.ones(log.n_ticks, bool)


def _plot_error(log: RunLog, ax, c: int) -> None:
    """Figs. 23-25: the tracking error of one cylinder."""
    error_mm = 1000 * (log.pos(c) - log.ref(c))
    rms = float(np.sqrt(np.mean(error_mm[_main_rows(log)] ** 2)))
    _shade_segments(log, ax)
    ax.plot(log.t, error_mm, lw=0.8, color="C3")
    ax.set(xlabel="t (s)", ylabel="error (mm)", title=f"tracking error, cylinder {c} (rms {rms:.3f} mm)")
    ax.grid(alpha=0.3)


def _plot_signal_response(log: RunLog, ax, c: int) -> None:
    """Fig. 14: the test signal (reference under P control), the response, and the valve command it caused."""
    ax.plot(log.t, 1000 * log.ref(c), lw=0.8, color="0.4", label="test signal")
    ax.plot(log.t, 1000 * log.pos(c), lw=1.0, color="C0", label="response")
    ax.set(xlabel="t (s)", ylabel="stroke position (mm)", title=f"test signal and response, cylinder {c}")
    valve = ax.twinx()
    valve.plot(log.t, log.u(c), lw=0.6, color="C1", alpha=0.7)
    valve.set_ylabel("valve command (V)", color="C1")
    ax.legend(fontsize="small", loc="upper left")
    ax.grid(alpha=0.3)
