"""Fast checks of the diagnosis building blocks: timing convention, delay interpolation, noise floor, patch schema."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.data import LogArrays
from identification.diagnosis.engine import default_start
from identification.diagnosis.model import CANDIDATES, N_NOM, delayed, simulate
from identification.diagnosis.patch import patch_dict, to_toml
from identification.diagnosis.windows import build_windows, measurement_sigma, window_floor
from rig.config import merge_tables, parse_config


def nominal_log(n=3000, seed=0, noise=2e-5, delay_ticks=1):
    """A P loop on the nominal model (one parameter set), 0.2 ms steps, logged the docs/timing.md way."""
    rng = np.random.default_rng(seed)
    a, b, kp, dt = 9.0, 21.0, 25.0, 0.01
    t = np.arange(n) * dt
    ref = 0.15 + 0.01 * np.sin(2 * np.pi * 0.7 * t) + 0.005 * np.sin(2 * np.pi * 2.3 * t + 1)
    x, v, held = 0.15, 0.0, [0.0] * delay_ticks
    pos, u = np.empty(n), np.empty(n)
    for k in range(n):
        pos[k] = x + rng.normal(0, noise)
        u[k] = kp * (ref[k] - pos[k])
        applied = held[0]
        for _ in range(50):  # fine explicit steps, so integration error stays far below the noise
            v += 0.0002 * (a * applied - b * v)
            x += 0.0002 * v
        held = held[1:] + [u[k]]
    return LogArrays("synthetic", 100.0, ref[None], pos[None], u[None], delay_ticks, "p", kp, (1,))


def test_applied_command_is_one_tick_late():
    log = nominal_log(50)
    applied = log.applied_u()
    assert applied[0, 0] == 0.0 and np.allclose(applied[0, 1:], log.u[0, :-1])


def test_fractional_delay_interpolates_between_ticks():
    u = np.arange(10.0)[None, :]
    out = delayed(u, np.array([1.25]), np.zeros(10, int))
    assert np.allclose(out[0, 3:], np.arange(3, 10) - 1.25)


def test_nominal_model_predicts_its_own_loop_at_the_noise_floor():
    log = nominal_log()
    ws = build_windows([log], 40, 10)
    ws.direction_rule = "spool"
    theta = np.c_[[[9.0, 9.0, 21.0, 21.0]], np.zeros((1, N_NOM - 4))]
    err = simulate(ws, theta, None) - ws.y
    floor = window_floor(measurement_sigma([log]), np.array([21.0]), 40, 0.01)
    assert np.sqrt(np.mean(err**2)) < 1.3 * floor[0]
    wrong = theta.copy()
    wrong[:, :2] *= 0.8
    assert np.sqrt(np.mean((simulate(ws, wrong, None) - ws.y) ** 2)) > 3 * floor[0]


def test_noise_sigma_recovered_from_the_positions():
    log = nominal_log(noise=5e-5)
    assert abs(measurement_sigma([log])[0] - 5e-5) < 1e-5


def test_every_candidate_reduces_to_the_nominal_at_its_neutral_parameters():
    log = nominal_log(1000)
    ws = build_windows([log], 30, 20)
    nominal = simulate(ws, default_start(1), None)
    neutral = {"friction": (0.0, 1.0, 0.01, 0.0), "deadband": (0.0, 0.0), "valve_dynamics": (1e6, 0.7), "delay": (0.0,),
               "compressibility": (1e-6, 1.0), "saturation": (10.0, 10.0), "backlash": (0.0,), "load_bias": (0.0,)}
    for name, params in neutral.items():
        theta = np.c_[default_start(1), np.array([params])]
        assert np.allclose(simulate(ws, theta, CANDIDATES[name]), nominal, atol=2e-6), name


def test_patch_for_every_effect_is_valid_sim_config():
    nominal = default_start(2)
    fitted = {"friction": (2.0, 1.4, 0.01, 0.002), "deadband": (0.1, 0.2), "valve_dynamics": (120.0, 0.7), "delay": (0.012,),
              "compressibility": (0.01, 0.7), "saturation": (0.3, 10.0), "backlash": (0.0008,), "load_bias": (-1.2,)}
    for name in CANDIDATES:
        patch = patch_dict(name, [2, 5], np.c_[nominal, np.tile(fitted[name], (2, 1))])
        text = to_toml(patch, "test")
        cfg = parse_config(text, "sim_patch.toml")
        assert getattr(cfg.sim.effects, name).cylinders == (2, 5)
        merged = parse_config("", "base", merge_tables({"sim": {"seed": 3}}, patch))
        assert merged.sim.seed == 3


def test_an_effect_that_worsens_the_held_out_gap_is_never_the_answer(monkeypatch):
    """A candidate that fits the fit logs best but doubles the held-out gap: the verdict falls back (issue 15)."""
    from types import SimpleNamespace

    from identification.diagnosis import engine
    from identification.diagnosis.model import CANDIDATES

    monkeypatch.setattr(engine, "per_cylinder_gaps", lambda diag: [])
    n = 6
    floor = np.full(n, 1e-4)
    fit_gap = np.r_[1.4e-4, 1.4e-4, np.full(n - 2, 1e-4)]  # two cylinders 1.4x their floor (gap_factor 1.3 below)
    fits = {name: SimpleNamespace(rms=fit_gap.copy(), n_points=1000, candidate=c, theta=np.zeros((n, 12)))
            for name, c in CANDIDATES.items()}
    fits["backlash"].rms = np.r_[1.05e-4, 1.05e-4, np.full(n - 2, 1e-4)]
    holdout = {name: np.full(n, 1.2e-4) for name in CANDIDATES} | {"nominal": np.full(n, 1.2e-4), "refit": np.full(n, 1.2e-4)}

    def diag_with(held_backlash):
        holdout["backlash"] = np.r_[held_backlash, held_backlash, np.full(n - 2, 1.2e-4)]
        return SimpleNamespace(fit_gap=fit_gap, floor=floor, fits=fits, holdout=dict(holdout), floor_holdout=np.full(n, 1e-4),
                               cylinder_ids=(1, 2, 3, 4, 5, 6), notes=[], refit=SimpleNamespace(rms=fit_gap.copy()),
                               structure_ratio=0.0, noise_floor=None, own_rows={})

    settings = engine.Settings(gap_factor=1.3)
    helps = diag_with(0.9e-4)
    engine.decide(helps, settings)
    assert helps.effect == "backlash" and helps.cylinders == [1, 2]
    worse = diag_with(2.3e-4)  # the "fix" nearly doubles the held-out error (the clean-rig miss of issue 15: -91 %)
    engine.decide(worse, settings)
    assert worse.effect == "none" and worse.cylinders == [] and "held-out gap worse" in worse.notes[-1]


def test_a_close_runner_up_the_held_out_data_clearly_prefer_is_taken(monkeypatch):
    """Two candidates fitting the fit logs within a few % of each other (an oil lag and a delay on one leg of a
    platform): the one whose held-out gap is clearly smaller is the verdict, and a note says the held-out data chose;
    a runner-up only a little better held out, or further behind on the fit data, leaves the best standing."""
    from types import SimpleNamespace

    from identification.diagnosis import engine
    from identification.diagnosis.model import CANDIDATES

    monkeypatch.setattr(engine, "per_cylinder_gaps", lambda diag: [])
    n = 6
    floor = np.full(n, 1e-4)
    fit_gap = np.r_[5e-4, np.full(n - 1, 1e-4)]

    def diag_with(compressibility_fit, compressibility_held):
        fits = {name: SimpleNamespace(rms=fit_gap.copy(), n_points=1000, candidate=c, theta=np.zeros((n, 12)))
                for name, c in CANDIDATES.items()}
        fits["delay"].rms = np.r_[2.0e-4, np.full(n - 1, 1e-4)]
        fits["compressibility"].rms = np.r_[compressibility_fit, np.full(n - 1, 1e-4)]
        holdout = {name: np.full(n, 6e-4) for name in CANDIDATES} | {"nominal": np.full(n, 6e-4), "refit": np.full(n, 6e-4)}
        holdout["delay"] = np.r_[3.2e-4, np.full(n - 1, 1e-4)]
        holdout["compressibility"] = np.r_[compressibility_held, np.full(n - 1, 1e-4)]
        diag = SimpleNamespace(fit_gap=fit_gap, floor=floor, fits=fits, holdout=holdout, floor_holdout=floor,
                               cylinder_ids=(1, 2, 3, 4, 5, 6), notes=[], refit=SimpleNamespace(rms=fit_gap.copy()),
                               structure_ratio=0.0, noise_floor=None, own_rows={})
        engine.decide(diag, engine.Settings())
        return diag

    clearly = diag_with(2.02e-4, 2.3e-4)  # 1 % behind on the fit data, 28 % smaller held out
    assert clearly.effect == "compressibility" and clearly.cylinders == [1]
    assert clearly.ranking[0]["effect"] == "compressibility" and "held-out data broke a tie" in clearly.notes[-1]
    assert diag_with(2.02e-4, 3.0e-4).effect == "delay"  # 6 % smaller held out: not clearly
    assert diag_with(2.6e-4, 2.3e-4).effect == "delay"  # far behind on the fit data


def test_the_compiled_window_loop_matches_the_numpy_one_for_every_form(monkeypatch):
    from identification.diagnosis import model

    rng = np.random.default_rng(3)
    log = nominal_log(1200)
    ws = build_windows([log, log], 30, 7)
    for rule in ("spool", "motion"):
        ws.direction_rule = rule
        for name in [None, *CANDIDATES]:
            cand = CANDIDATES[name] if name else None
            theta = default_start(1)
            if cand is not None:
                theta = np.c_[theta, [[lo + (hi - lo) * rng.uniform(0.2, 0.8) for lo, hi in zip(cand.lower, cand.upper)]]]
            theta[:, 4:6] = [[0.004, 0.05]]  # a null offset and slope, so every term of the drive is exercised
            fast = simulate(ws, theta, cand)
            monkeypatch.setattr(model, "loop_of", lambda form, run, state: None)
            slow = simulate(ws, theta, cand)
            monkeypatch.undo()
            assert np.allclose(fast, slow, rtol=0, atol=1e-12), (rule, name, np.max(np.abs(fast - slow)))


def test_kept_window_inputs_follow_the_windows_and_the_effect_parameters():
    """simulate reuses a recent call's command and pull (model.window_inputs) only for the same arrays and the same
    effect parameters: other commands, another delay or other windows give their own prediction."""
    from dataclasses import replace

    log = nominal_log(1000)
    ws = build_windows([log], 30, 20)
    theta = np.c_[default_start(1), [[0.02]]]
    delay = CANDIDATES["delay"]
    first = simulate(ws, theta, delay)
    assert np.array_equal(simulate(ws, theta, delay), first)
    other_delay = theta.copy()
    other_delay[:, -1] = 0.03
    assert not np.allclose(simulate(ws, other_delay, delay), first)
    louder = replace(ws, u_applied=1.5 * ws.u_applied)
    assert not np.allclose(simulate(louder, theta, delay), first)
    nominal = simulate(ws, theta[:, :-1], None)
    assert not np.allclose(nominal, first)
    fresh = replace(ws, u_applied=ws.u_applied.copy())  # equal data in new arrays: the same numbers, computed anew
    assert np.array_equal(simulate(fresh, theta, delay), first)


def test_the_oil_lags_regression_columns_are_the_tick_means_of_a_first_order_lag():
    """forms.compressibility.held_lag against the lag integrated finely: a tick-held input, each tick's mean."""
    from identification.diagnosis.forms.compressibility import held_lag

    rng = np.random.default_rng(5)
    x, dt, tau, fine = rng.normal(size=60), 0.01, 0.02, 200
    state, means = x[0], []
    for value in x:
        samples = []
        for _ in range(fine):
            state += (value - state) * (1 - np.exp(-dt / fine / tau))
            samples.append(state)
        means.append(np.mean(samples))
    assert np.allclose(held_lag(x, tau, dt), means, atol=0.01 * np.abs(x).max())


def test_rods_rebuilt_behind_sensor_play_come_close_to_the_stand_ins_own():
    """forms.backlash.rebuilt_rods on a stand-in's played readings (1.4 mm of play, 12-bit LVDT, 20 um noise) against
    the rods the stand-in moved: far closer than the readings, in stroke and in the band the coupling estimate reads."""
    import sys
    from pathlib import Path

    from identification.diagnosis.coupling import mean_tick_acceleration
    from identification.diagnosis.coupling_fit import in_band
    from identification.diagnosis.forms.backlash import rebuilt_rods
    from identification.diagnosis.played_rods import reading_steps

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "standin"))
    import foreign_rig as fr

    rig = fr.StandIn(convention=0, coupled=False, seed=4, effects=fr.Effects(play_m=np.array([0.0014, 0, 0, 0, 0, 0])))
    run = rig.run(fr.motion_run(30, seed=2))
    reading, rod = run["pos"][:, 0], run["rod"][:, 0]
    log = LogArrays(name="run", rate_hz=100.0, ref=run["ref"].T, pos=run["pos"].T, u=run["u"].T)
    rebuilt = rebuilt_rods(reading, 0.0014, float(reading_steps([log])[0]))

    def errors(strokes):
        band = in_band(mean_tick_acceleration((strokes - rod)[None], 0.01), 100.0)
        return np.sqrt(np.mean((strokes - rod) ** 2)), np.sqrt(np.mean(band**2))

    (read_m, read_acc), (rebuilt_m, rebuilt_acc) = errors(reading), errors(rebuilt)
    assert read_m > 0.5e-3  # the play shows: about half its width off
    assert rebuilt_m < 0.3 * read_m and rebuilt_acc < 0.4 * read_acc
