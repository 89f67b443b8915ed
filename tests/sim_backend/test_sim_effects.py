"""One test per unmodelled effect: its signature is visible in what the plant does or what the sensor reads."""
import numpy as np
import pytest

from rig.config import ConfigError, RigConfig, parse_config
from sim_backend.plant import Plant

ALL = [1, 2, 3, 4, 5, 6]
RATE_HZ = 100.0


def plant_with(effects: dict | None = None, **sim) -> Plant:
    return Plant(RigConfig.model_validate({"sim": {"effects": effects or {}, **sim}}))


def p_loop(plant: Plant, ref_of_t, seconds: float, kp: float = 25.0):
    """The delayed P loop of docs/timing.md; returns t, ref, measured, true stroke, true speed (ticks x 6)."""
    n = int(round(seconds * RATE_HZ))
    out = {k: np.empty((n, 6)) for k in ("ref", "meas", "true", "speed")}
    t = np.arange(n) / RATE_HZ
    u_prev = np.zeros(6)
    for k in range(n):
        out["ref"][k] = ref_of_t(t[k])
        out["meas"][k] = plant.cal.counts_to_m(plant.adc_counts())
        out["true"][k] = plant.true_stroke_m()
        out["speed"][k] = plant.stroke_speed_m_per_s()
        plant.set_valve_volts(u_prev)
        u_prev = kp * (out["ref"][k] - out["meas"][k])
        plant.advance(1.0 / RATE_HZ)
    return t, out


def open_loop(plant: Plant, volts_of_t, seconds: float, dt: float = 0.001):
    """Valve volts as a function of time, updated every dt; returns t, true stroke, speed (steps x 6)."""
    n = int(round(seconds / dt))
    t = np.arange(n) * dt
    stroke, speed = np.empty((n, 6)), np.empty((n, 6))
    for k in range(n):
        stroke[k], speed[k] = plant.true_stroke_m(), plant.stroke_speed_m_per_s()
        plant.set_valve_volts(volts_of_t(t[k]))
        plant.advance(dt)
    return t, stroke, speed


def fundamental_phase(t, x, f):
    """Phase (rad) of the frequency-f component of x over whole periods."""
    return float(np.angle(np.sum(x * np.exp(-2j * np.pi * f * t))))


def test_friction_sticks_at_reversals():
    def stuck_ticks(effects):
        plant = plant_with(effects)
        _, rec = p_loop(plant, lambda t: np.full(6, 0.15 + 0.01 * np.sin(2 * np.pi * 0.5 * t)), 4.0)
        return int(np.sum(np.abs(rec["speed"][100:, 0]) < 1e-9)), rec

    smooth, _ = stuck_ticks({})
    sticky, rec = stuck_ticks({"friction": {"cylinders": ALL, "coulomb_n": 150.0, "static_n": 250.0}})
    assert smooth == 0
    # 3 s after the lead-in hold 3 reversals; each dwells several ticks at exactly zero speed
    assert sticky >= 3 * 3
    # and the stick shows as a tracking error peak at the reversals
    err = np.abs(rec["ref"][100:, 0] - rec["true"][100:, 0])
    assert err.max() > 1e-3


def test_deadband_swallows_small_inputs_asymmetrically():
    db = {"deadband": {"cylinders": ALL, "positive_v": 0.2, "negative_v": 0.3}}
    for volts in (0.15, -0.25):
        _, stroke, _ = open_loop(plant_with(db), lambda t: np.full(6, volts), 0.3)
        assert np.max(np.abs(stroke[-1] - stroke[0])) < 2e-6
    _, with_db, _ = open_loop(plant_with(db), lambda t: np.full(6, 0.5), 0.3)
    _, shifted, _ = open_loop(plant_with(), lambda t: np.full(6, 0.3), 0.3)
    np.testing.assert_allclose(with_db[-1] - with_db[0], shifted[-1] - shifted[0], rtol=1e-6)
    _, moving, _ = open_loop(plant_with(db), lambda t: np.full(6, -0.25 - 0.1), 0.3)
    assert np.all(moving[-1] - moving[0] < -1e-4)


def test_valve_dynamics_is_a_second_order_spool_lag():
    wn, zeta, f = 300.0, 0.5, 30.0
    plant = plant_with({"valve_dynamics": {"cylinders": [2], "natural_frequency_rad_s": wn, "damping_ratio": zeta}}, dt_s=0.0005)
    n, dt = 2000, 0.0002
    t = np.arange(n) * dt
    spool = np.empty(n)
    for k in range(n):
        spool[k] = plant.spool_v()[1]
        plant.set_valve_volts(np.full(6, 0.2 * np.sin(2 * np.pi * f * t[k])))
        plant.advance(dt)
    keep = t >= t[-1] - 10 / f  # last 10 periods, transient gone
    lag = fundamental_phase(t[keep], 0.2 * np.sin(2 * np.pi * f * t[keep]), f) - fundamental_phase(t[keep], spool[keep], f)
    r = 2 * np.pi * f / wn
    expected = np.arctan2(2 * zeta * r, 1 - r**2)
    assert lag == pytest.approx(expected, abs=np.deg2rad(2.5))
    gain = np.abs(np.sum(spool[keep] * np.exp(-2j * np.pi * f * t[keep]))) / np.abs(np.sum(0.2 * np.sin(2 * np.pi * f * t[keep]) * np.exp(-2j * np.pi * f * t[keep])))
    assert gain == pytest.approx(1 / np.hypot(1 - r**2, 2 * zeta * r), rel=0.03)


def test_delay_shifts_phase_linearly_in_frequency():
    tau = 0.015  # 1.5 control ticks
    shifts = []
    freqs = (1.0, 2.0, 4.0)
    for f in freqs:
        phases = []
        for effects in ({}, {"delay": {"cylinders": ALL, "delay_s": tau}}):
            t, _, speed = open_loop(plant_with(effects), lambda t: np.full(6, 0.3 * np.sin(2 * np.pi * f * t)), 2.0)
            keep = t >= 1.0
            phases.append(fundamental_phase(t[keep], speed[keep, 0], f))
        shifts.append(np.angle(np.exp(1j * (phases[0] - phases[1]))))
    np.testing.assert_allclose(shifts, [2 * np.pi * f * tau for f in freqs], atol=np.deg2rad(1.0))


def rise_time_50(t, v):
    return float(np.interp(0.5 * v[-1], v, t))


def linear_heave_rise_lag(cfg, beta, v0, volts):
    """50 % rise-time lag of the heave speed from Eq. (5) + Newton (3 states) vs Eq. (7) (1 state), by expm."""
    from scipy.linalg import expm

    from sim_backend.plant import derived_hydraulics

    hyd = cfg.sim.hydraulics
    a1, a2, r0, ki = hyd.area_a1_m2, hyd.area_a2_m2, hyd.resistance_r0, hyd.flow_gain
    k1, k2 = hyd.flow_coeff_expansion, hyd.pressure_coeff_expansion
    ksv = hyd.torque_motor_gain_m_per_ma * hyd.servo_amp_gain_ma_per_v
    mass, ca = 54.92 + hyd.rod_mass_kg[0], hyd.rod_damping_expansion_n_s_per_m[0]
    vol1, vol2 = v0 + a1 * 0.15, v0 + a2 * 0.15
    A = np.array([[-ca / mass, a1 / mass, -a2 / mass],
                  [-beta / vol1 * a1, -beta / (vol1 * k1 * r0), 0.0],
                  [beta / vol2 * a2, 0.0, -beta / (vol2 * k2 * r0)]])
    b = np.array([0.0, beta / vol1 * k1 * ki * ksv * volts, -beta / vol2 * k2 * ki * ksv * volts])
    d = derived_hydraulics(hyd)
    t = np.arange(0, 0.3, 1e-5)
    x_inf = -np.linalg.solve(A, b)
    step = expm(A * 1e-5)
    x, v3 = np.zeros(3), []
    for _ in t:
        v3.append(x[0])
        x = x_inf + step @ (x - x_inf)
    c_total = d["c_expansion_n_s_per_m"] + ca
    v1 = d["k_ksv_expansion_n_per_v"] * volts / c_total * (1 - np.exp(-c_total / mass * t))
    return rise_time_50(t, np.array(v3)) - rise_time_50(t, v1)


def test_compressibility_lags_the_force_as_eq5_predicts():
    from sim_backend import kernel as K

    beta, v0, dt = 2e8, 5e-4, 0.0001
    comp = {"compressibility": {"cylinders": ALL, "bulk_modulus_pa": beta, "dead_volume_m3": v0}}
    t, _, stiff = open_loop(plant_with(dt_s=dt), lambda t: np.full(6, 0.5), 0.3, dt)
    plant = plant_with(comp, dt_s=dt)
    _, _, soft = open_loop(plant, lambda t: np.full(6, 0.5), 0.3, dt)
    lag = rise_time_50(t, soft[:, 0]) - rise_time_50(t, stiff[:, 0])
    assert lag > 5e-4  # a visible force lag (a few ticks of 1 ms) ...
    assert lag == pytest.approx(linear_heave_rise_lag(plant.cfg, beta, v0, 0.5), rel=0.15)  # ... as Eq. (5) predicts
    assert soft[-1, 0] == pytest.approx(stiff[-1, 0], rel=0.01)  # same steady speed: Eq. (7) is its limit
    p1, _ = plant.pressures_pa()
    g, hyd = plant.gp, plant.cfg.sim.hydraulics
    p1_alg = g[K.G_K1E] ** 2 * g[K.G_R0] * g[K.G_KI] * g[K.G_KSV] * 0.5 - g[K.G_K1E] * g[K.G_R0] * hyd.area_a1_m2 * soft[-1, 0]
    assert p1[0] == pytest.approx(p1_alg, rel=0.01)


def test_stiff_oil_stays_stable_at_the_default_step():
    """beta = 1.4e9 with small volumes relaxes at ~2e4 1/s, far beyond explicit RK4 at 1 ms."""
    comp = {"compressibility": {"cylinders": ALL, "bulk_modulus_pa": 1.4e9, "dead_volume_m3": 2e-5}}
    plant = plant_with(comp)
    _, _, soft = open_loop(plant, lambda t: np.full(6, 0.5), 0.3, 0.001)
    _, _, stiff = open_loop(plant_with(), lambda t: np.full(6, 0.5), 0.3, 0.001)
    np.testing.assert_allclose(soft[-1], stiff[-1], rtol=0.01)
    assert np.all(np.abs(np.diff(soft[:, 0])) < 0.02)  # no numerical chatter


def test_saturation_limits_the_spool_per_direction():
    sat = {"saturation": {"cylinders": ALL, "expansion_v": 2.0, "retraction_v": 1.0}}
    for big, limit in ((8.0, 2.0), (-8.0, -1.0)):
        _, _, sat_speed = open_loop(plant_with(sat), lambda t: np.full(6, big), 0.05)
        _, _, ref_speed = open_loop(plant_with(), lambda t: np.full(6, limit), 0.05)
        np.testing.assert_allclose(sat_speed[-1], ref_speed[-1], rtol=1e-9)
        _, _, free_speed = open_loop(plant_with(), lambda t: np.full(6, big), 0.05)
        assert np.all(np.abs(free_speed[-1]) > 2 * np.abs(sat_speed[-1]))


def test_backlash_reads_half_the_play_behind_the_rod():
    width = 0.001
    plant = plant_with({"backlash": {"cylinders": [4], "width_m": width}})
    readings, truth = [], []
    for volts, ticks in ((0.03, 60), (-0.03, 100)):
        for _ in range(ticks):
            plant.set_valve_volts(np.full(6, volts))
            plant.advance(0.01)
            readings.append(plant.measured_stroke_m()[3])
            truth.append(plant.true_stroke_m()[3])
    readings, truth = np.array(readings), np.array(truth)
    lag = readings - truth
    assert lag[45:60] == pytest.approx(-width / 2, abs=1e-9)  # expanding: the core trails by half the play
    assert lag[-10:] == pytest.approx(+width / 2, abs=1e-9)  # retracting: the other side
    # after the reversal the reading stands still while the rod crosses the whole play
    flat = np.abs(np.diff(readings)) < 1e-12
    start = 58 + int(np.argmax(flat[58:]))
    end = start + int(np.argmin(flat[start:]))
    assert end - start >= 3
    assert np.ptp(truth[start:end + 1]) == pytest.approx(width, rel=0.1)
    other = plant_with()
    assert np.max(np.abs(other.measured_stroke_m() - other.true_stroke_m())) < 1e-12


def test_load_bias_offsets_the_p_loop_by_force_over_stiffness():
    force = -200.0
    runs = []
    for effects in ({}, {"load_bias": {"cylinders": [3], "force_n": force}}):
        _, rec = p_loop(plant_with(effects, sensor={"noise_std_m": 0.0}), lambda t: np.full(6, 0.15), 3.0)
        runs.append(rec["true"][-50:].mean(axis=0))
    offset = runs[1] - runs[0]
    k_ksv = Plant(RigConfig()).hydraulics["k_ksv_expansion_n_per_v"]
    assert offset[2] == pytest.approx(force / (25.0 * k_ksv), rel=0.1)
    assert np.max(np.abs(np.delete(offset, 2))) < 0.3 * abs(offset[2])


def test_sensor_noise_and_adc_quantisation():
    plant = plant_with(sensor={"noise_std_m": 2e-4})
    counts = []
    for _ in range(400):
        counts.append(plant.adc_counts())
        plant.advance(0.01)
    counts = np.array(counts)
    assert counts.dtype.kind == "i"
    meters = plant.cal.counts_to_m(counts)
    assert np.std(meters - plant.true_stroke_m(), axis=0) == pytest.approx(np.full(6, 2e-4), rel=0.15)
    quiet = plant_with()
    reading = quiet.cal.counts_to_m(quiet.adc_counts())
    assert np.all(np.abs(reading - quiet.true_stroke_m()) <= quiet.cal.m_per_count / 2 + 1e-12)
    again = plant_with(sensor={"noise_std_m": 2e-4})
    np.testing.assert_array_equal(again.adc_counts(), counts[0])  # deterministic for the seed


def test_a_diagnosis_patch_merges_onto_a_config():
    base = "[sim]\nseed = 3\n[sim.effects.friction]\ncylinders = [1]\n"
    patch = {"sim": {"effects": {"friction": {"cylinders": [2], "coulomb_n": 80.0}, "delay": {"cylinders": [2, 5], "delay_s": [0.004, 0.012]}}}}
    cfg = parse_config(base, "rig.toml", overrides=patch)
    plant = Plant(cfg)
    from sim_backend import kernel as K

    assert plant.cp[K.FR_ON].tolist() == [0, 1, 0, 0, 0, 0]
    assert plant.cp[K.FR_FC, 1] == 80.0
    np.testing.assert_allclose(plant.delay_s, [0, 0.004, 0, 0, 0.012, 0])
    with pytest.raises(ConfigError, match=r"sim.effects.delay.*2 values for 1 cylinders"):
        parse_config("[sim.effects.delay]\ncylinders = [3]\ndelay_s = [0.01, 0.02]\n", "patch.toml")
    with pytest.raises(ConfigError, match=r"sim.effects.friction.*7 is not a cylinder"):
        parse_config("[sim.effects.friction]\ncylinders = [7]\n", "patch.toml")


def test_stiction_holds_below_breakaway_and_slips_above():
    fric = {"friction": {"cylinders": ALL, "coulomb_n": 150.0, "static_n": 250.0}}
    k_ksv = Plant(RigConfig()).hydraulics["k_ksv_expansion_n_per_v"]
    below, above = 0.8 * 250.0 / k_ksv, 1.3 * 250.0 / k_ksv  # valve volts whose force is under / over F_s
    _, held, _ = open_loop(plant_with(fric), lambda t: np.full(6, below), 0.3)
    assert np.max(np.abs(held - held[0])) < 1e-9  # all six legs stuck: the platform does not move
    plant = plant_with(fric)
    _, slid, _ = open_loop(plant, lambda t: np.full(6, above), 0.3)
    assert np.all(slid[-1] - slid[0] > 1e-3) and not plant.stuck.any()


def derived_effect_lists() -> dict[str, tuple[str, ...]]:
    """Every place that lists the effects, as it stands: each must be the registry's list (rig.effects)."""
    import importlib

    from controller.scenarios import EFFECTS as SCENARIO_EFFECTS
    from identification.diagnosis.model import CANDIDATES, FORMS
    from rig.cfg_sim import EffectsSection
    from rig.effects import EFFECTS
    from sim_backend import effects as sim_effects
    from sim_backend.effects import hooks
    from sim_backend.params import ROW

    def present(names, check):
        return tuple(n for n in names if check(n))

    return {
        "config schema [sim.effects]": tuple(EffectsSection.model_fields),
        "sim physics modules": present(EFFECTS, lambda n: importlib.util.find_spec(f"{sim_effects.__name__}.{n}") is not None),
        "plant parameter rows": present(EFFECTS, lambda n: all(r in ROW for r in EFFECTS[n].rows)),
        "diagnosis candidates": tuple(CANDIDATES),
        "diagnosis forms": tuple(FORMS),
        "sim hooks": tuple(n for n in EFFECTS if any(n in names for names in hooks.PLUGGED.values())),
        "scenario samplers": SCENARIO_EFFECTS,
        "sim_backend.effects.NAMES": tuple(sim_effects.NAMES),
    }


def registry_disagreements(lists: dict[str, tuple[str, ...]]) -> list[str]:
    from rig.effects import NAMES

    return [f"{place}: {list(names)} is not the registry's {list(NAMES)}" for place, names in lists.items() if tuple(names) != NAMES]


def test_every_effect_list_is_the_registry():
    assert registry_disagreements(derived_effect_lists()) == []


def test_the_registry_check_names_a_place_missing_an_effect():
    lists = derived_effect_lists()
    lists["diagnosis candidates"] = tuple(n for n in lists["diagnosis candidates"] if n != "backlash")
    assert [d.split(":")[0] for d in registry_disagreements(lists)] == ["diagnosis candidates"]


def test_each_descriptor_fills_its_rows_and_its_patch_and_sampler_are_valid_config():
    from identification.diagnosis.engine import default_start
    from identification.diagnosis.patch import patch_dict
    from rig.effects import EFFECTS
    from sim_backend import kernel as K

    for name, spec in EFFECTS.items():
        params = spec.sample(np.random.default_rng(1))
        plant = plant_with({name: {"cylinders": [2], **params}})
        for config_field, row in spec.plant_rows.items():
            assert plant.cp[K.ROW[row], 1] == pytest.approx(getattr(getattr(plant.cfg.sim.effects, name), config_field)), (name, row)
        if spec.on_row:
            assert plant.cp[K.ROW[spec.on_row]].tolist() == [0, 1, 0, 0, 0, 0], name
        fitted = np.c_[default_start(1), np.array([[0.5 * (lo + hi) for lo, hi in zip(spec.candidate.lower, spec.candidate.upper)]])]
        table = patch_dict(name, [2], fitted)["sim"]["effects"][name]
        assert set(table) - {"cylinders"} <= set(spec.config.model_fields), name
        parse_config("", "patch", overrides={"sim": {"effects": {name: table}}})


def test_every_effect_has_one_hook_implementation_and_one_form_acting_at_the_same_point():
    from identification.diagnosis.forms import base, module as form_module
    from rig.effects import EFFECTS, HOOKS
    from sim_backend.effects import hooks, module

    every_piece = {piece.function for piece in hooks.PIECES.values()}
    for name, spec in EFFECTS.items():
        assert spec.hook in HOOKS and spec.hook in base.POINTS, name
        implemented = {f for f in every_piece if callable(getattr(module(name), f, None))}
        assert implemented == set(hooks.pieces_of(spec.hook)), name  # all of its hook's pieces, none of another's
        form = form_module(name).FORM
        assert isinstance(form, base.Form), name
        assert base.overridden(form) and base.overridden(form) <= base.POINTS[spec.hook], (name, base.overridden(form))
    assert set(HOOKS) == set(base.POINTS) == {piece.hook for piece in hooks.PIECES.values()}
    assert hooks.PLUGGED == {h: tuple(n for n, s in EFFECTS.items() if s.hook == h) for h in HOOKS}


def test_hooks_compose_in_registry_order_and_do_nothing_without_an_effect():
    from sim_backend import kernel as K
    from sim_backend.effects import deadband, hooks, load_bias

    assert hooks.PLUGGED["spool_opening"] == ("deadband", "saturation")
    cp = np.zeros((K.NPARAM, 6))
    cp[K.DB_ON, 0], cp[K.DB_POS, 0], cp[K.DB_NEG, 0] = 1.0, 0.5, 0.5
    cp[K.SAT_ON, 0], cp[K.SAT_E, 0], cp[K.SAT_R, 0] = 1.0, 1.0, 1.0
    assert K.effective_spool(3.0, cp, 0) == 1.0  # dead-band first (3 - 0.5), then the limit
    assert K.effective_spool(1.2, cp, 0) == pytest.approx(0.7)  # inside the limit once the band is taken off
    assert hooks.compose("leg_force", ("load_bias",)) is load_bias.force
    assert hooks.compose("spool_opening", ("deadband",)) is deadband.effective
    nothing = {k: hooks.compose(k, ()) for k in hooks.PIECES}
    assert nothing["spool_opening"](0.3, cp, 0) == 0.3 and nothing["leg_force"](0.1, cp, 0) == 0.0
    assert nothing["sensor_position"](0.1, 0.2, cp, 0) == 0.2 and not nothing["chamber_on"](cp, 0)
    assert nothing["spool_rates"](0.1, 0.2, 0.4, cp, 0) == (0.4, 0.0, 0.0)
    assert nothing["hold_input"](0.3, cp, 0) == 0.3 and nothing["input_delay_s"](cp, 0) == 0.0
    assert not nothing["starts_stuck"](cp, 0) and nothing["fastest_mode"](cp, 0) == 0.0
    hist, head = nothing["input_history"](np.zeros(6), np.arange(6.0))
    assert hist.shape == (2, 6) and np.all(hist == np.arange(6.0)) and head.tolist() == [0]
    with pytest.raises(ValueError, match="hook 'stick_slip' holds one effect"):
        hooks.compose("stick_or_slip", ("friction", "friction"))


def test_the_holding_input_inverts_the_spool_opening_in_reverse_registry_order():
    from sim_backend import kernel as K
    from sim_backend.effects import hooks

    cp = np.zeros((K.NPARAM, 6))
    cp[K.DB_ON, 0], cp[K.DB_POS, 0], cp[K.DB_NEG, 0] = 1.0, 0.5, 0.25
    cp[K.SAT_ON, 0], cp[K.SAT_E, 0], cp[K.SAT_R, 0] = 1.0, 1.0, 1.0
    for opening in (0.7, -0.7, 0.0, 1e-3):
        x = hooks.hold_input(opening, cp, 0)
        assert K.effective_spool(x, cp, 0) == pytest.approx(opening, abs=1e-15), opening
    assert hooks.hold_input(0.7, cp, 0) == pytest.approx(1.2) and hooks.hold_input(-0.7, cp, 0) == pytest.approx(-0.95)
    # (first, then) inverts as then's inverse first: x -> 2x then +1 is undone by -1 then /2
    undo = hooks.PIECES["hold_input"].combine(lambda x, cp, i: x / 2, lambda x, cp, i: x - 1)
    assert undo(5.0, cp, 0) == 2.0


THROWAWAY_SIM = '''"""push: a constant extra force on the rod, N (the throwaway effect of test_sim_effects)."""
from sim_backend.jit import njit
from sim_backend.params import ROW

PU_F = ROW["PU_F"]


@njit
def force(v, cp, i):
    return cp[PU_F, i]
'''

THROWAWAY_FORM = '''"""push's candidate form: a constant extra acceleration."""
from identification.diagnosis.forms.base import Form


class Push(Form):
    def bias(self, params):
        return params[:, 0][:, None]


FORM = Push()
'''

# Run in a fresh interpreter: the descriptor is added to the registry before anything derives from it, and
# the effect's two files sit in a scratch directory on the packages' paths. No other file is touched.
THROWAWAY_RUN = '''
import json, sys
import numpy as np
from pydantic import Field
import rig.effects as E

class PushEffect(E.Effect):
    """A constant push on the rod."""
    force_n: E.AnyPC = Field(0.0, description="push, N")

E.EFFECTS["push"] = E.EffectSpec(
    "push", PushEffect, {"force_n": "PU_F"}, None, (),
    E.CandidateSpec(("acceleration_m_per_s2",), (-20.0,), (20.0,), ((-1.0, 1.0),), "l'' = a u - b l' + g"),
    (E.PatchKey("force_n", 0, "times_mass"),), lambda rng: {"force_n": 100.0}, hook="leg_force")
E.NAMES = tuple(E.EFFECTS)
import identification.diagnosis.forms, sim_backend.effects
sim_backend.effects.__path__.append(sys.argv[1] + "/sim")
identification.diagnosis.forms.__path__.append(sys.argv[1] + "/forms")

from identification.diagnosis.model import CANDIDATES, FORMS
from rig.cfg_sim import EffectsSection
from rig.config import RigConfig
from sim_backend.effects import hooks
from sim_backend.plant import Plant

def run(effects, like):
    plant = Plant(RigConfig.model_validate({"sim": {"effects": effects}}))
    for name in ("y", "direction", "slip_sign", "stuck", "sensor", "u"):
        setattr(plant, name, getattr(like, name).copy())
    for k in range(50):
        plant.set_valve_volts(0.3 * np.sin(0.2 * k + np.arange(6)))
        plant.advance(0.01)
    return plant.y

def rest_speed(effects, volts=None):
    """Largest rod speed after 0.2 s at the holding input (or at `volts`), m/s, and the holding input."""
    plant = Plant(RigConfig.model_validate({"sim": {"effects": effects}}))
    hold = plant.holding_volts()
    plant.set_valve_volts(hold if volts is None else volts)
    plant.advance(0.2)
    return float(np.max(np.abs(plant.stroke_speed_m_per_s()))), hold

start = Plant(RigConfig())
push = {"push": {"cylinders": [2], "force_n": 150.0}}
pushed = run(push, start)
biased = run({"load_bias": {"cylinders": [2], "force_n": 150.0}}, start)
rest_pushed, hold_pushed = rest_speed(push)
_, hold_biased = rest_speed({"load_bias": {"cylinders": [2], "force_n": 150.0}})
rest_both, hold_both = rest_speed({**push, "load_bias": {"cylinders": [2, 4], "force_n": -60.0}})
unheld, _ = rest_speed(push, start.holding_volts())
print(json.dumps({"schema": list(EffectsSection.model_fields), "candidates": list(CANDIDATES), "forms": list(FORMS),
                  "leg_force": list(hooks.PLUGGED["leg_force"]), "as_load_bias": bool(np.array_equal(pushed, biased)),
                  "moved": float(np.max(np.abs(pushed - run({}, start)))),
                  "rest_pushed": rest_pushed, "rest_both": rest_both, "unheld": unheld,
                  "hold_as_load_bias": bool(np.array_equal(hold_pushed, hold_biased)),
                  "hold_pushed": hold_pushed.tolist(), "hold_both": hold_both.tolist(),
                  "k_ksv_n_per_v": [start.hydraulics[f"k_ksv_{d}_n_per_v"] for d in ("expansion", "retraction")]}))
'''


def test_a_throwaway_effect_needs_only_its_descriptor_and_its_files(tmp_path):
    """A constant extra leg force: a descriptor plus a sim file and a form file act like load_bias, bit for bit,
    and the plant starts at rest in equilibrium with it (alone and summed with load_bias on the same leg)."""
    import json
    import subprocess
    import sys

    for folder, text in (("sim", THROWAWAY_SIM), ("forms", THROWAWAY_FORM)):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "push.py").write_text(text)
    done = subprocess.run([sys.executable, "-c", THROWAWAY_RUN, str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    for place in ("schema", "candidates", "forms"):
        assert out[place][-1] == "push", place
    assert out["leg_force"] == ["load_bias", "push"]
    assert out["as_load_bias"] and out["moved"] > 1e-5
    # the holding input takes the new force off the valve's share: the rods stay at rest ...
    assert out["hold_as_load_bias"]
    assert out["rest_pushed"] < 1e-9 and out["rest_both"] < 1e-9
    assert out["unheld"] > 1e-3  # ... which they do not at the holding input that ignores it
    # the forces at rest are summed: leg 2 has 150 - 60 N to spare (the valve retracts), leg 4 needs 60 N more
    k_expansion, k_retraction = out["k_ksv_n_per_v"]
    assert out["hold_both"][1] == pytest.approx(-90.0 / k_retraction, rel=1e-9)
    assert out["hold_both"][3] == pytest.approx(60.0 / k_expansion, rel=1e-9)
