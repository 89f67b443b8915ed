"""The leg-space coupling estimated from logs of a platform of unknown layout (coupling_fit.estimate_matrix): sensor
noise does not pull it short, independent legs with an own misfit are not taken for a platform, and the coupled
regression's fit tells the timing convention apart."""
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "standin"))
import foreign_rig as fr  # noqa: E402

from identification.diagnosis.coupling import Coupling  # noqa: E402
from identification.diagnosis.coupling_fit import COUPLED_SHARE, estimate_matrix  # noqa: E402
from identification.diagnosis.data import LogArrays  # noqa: E402


def ident_log(rig: fr.StandIn, periods: int = 8, seed: int = 3) -> LogArrays:
    run = rig.run(fr.periodic_test_signal(periods=periods, seed=seed))
    return LogArrays("ident", fr.RATE_HZ, run["ref"].T, run["pos"].T, run["u"].T, rig.convention, "p", fr.KP)


def test_sensor_noise_does_not_pull_the_estimated_coupling_short():
    """Unfiltered, the 20 um LVDT noise in the other legs' accelerations made rho ~20 % short on an identification
    record (errors in the regressors); in the platform's band the noisy and the noise-free estimates agree."""
    noisy = estimate_matrix([ident_log(fr.StandIn(convention=0, coupled=True, seed=8))], Coupling.none(6))
    exact = estimate_matrix([ident_log(fr.StandIn(convention=0, coupled=True, seed=8, noise_m=0.0, adc_bits=24))],
                            Coupling.none(6))
    ratio = np.sum(noisy.rho * exact.rho) / np.sum(exact.rho**2)
    assert abs(ratio - 1.0) < 0.05
    assert np.abs(noisy.rho - exact.rho).max() < 0.08


def test_independent_legs_with_an_own_misfit_are_not_a_platform():
    """A delay of 6 ms on every leg leaves each own law a residual that the other legs' signals (the same harmonics)
    fit by chance, aligned or not: only what they explain in step counts."""
    rig = fr.StandIn(convention=1, seed=11, effects=fr.Effects(transport_delay_s=np.full(6, 0.006)))
    log = ident_log(rig, periods=6, seed=1)
    for delay in (0, 1):
        assert estimate_matrix([replace(log, command_delay_ticks=delay)], Coupling.none(6)).explained_share < 0.4
    coupled = estimate_matrix([ident_log(fr.StandIn(convention=1, coupled=True, seed=11), periods=6, seed=1)],
                              Coupling.none(6))
    assert coupled.explained_share > max(0.9, COUPLED_SHARE)


def test_the_coupled_regression_fits_its_own_convention_better():
    """The coupled model fitted tick by tick with the command 0 and 1 tick late: the rig's own convention leaves the
    smaller residual on an identification record alone (identify's case), both conventions."""
    for convention in (0, 1):
        log = ident_log(fr.StandIn(convention=convention, coupled=True, seed=20 + convention), periods=10, seed=4)
        rss = {d: estimate_matrix([replace(log, command_delay_ticks=d)], Coupling.none(6)).rss_coupled for d in (0, 1)}
        assert rss[convention] < 0.9 * rss[1 - convention]


def test_a_lag_on_one_leg_stays_that_legs_own_with_its_own_effect_shapes():
    """A 20 ms transport delay on leg 2 of a platform: without its own past commands that leg's regression row takes
    the lag into its coupling terms, and the candidates fight a pull fitted around it. With them (the diagnosis'
    estimate, own_effects) the row stays near the clean platform's."""
    def leg_two_row(effects: fr.Effects, own_effects: bool) -> np.ndarray:
        log = ident_log(fr.StandIn(convention=1, coupled=True, seed=8, effects=effects), periods=6, seed=2)
        return estimate_matrix([log], Coupling.none(6), own_effects=own_effects).rho[1]

    delayed = fr.Effects(transport_delay_s=np.array([0, 0.02, 0, 0, 0, 0]))
    moved = {own: np.abs(leg_two_row(delayed, own) - leg_two_row(fr.Effects(), own)).max() for own in (False, True)}
    assert moved[False] > 0.15  # measured 0.22 of rho's up to 0.6
    assert moved[True] < 0.3 * moved[False]  # measured 0.025


def estimated_with_own_effects(rig: fr.StandIn) -> tuple[list[LogArrays], Coupling]:
    """A 6-period identification record and a 30 s run of the rig, and the coupling estimated from them beside the
    legs' own effect shapes (what the diagnosis starts its own rows from)."""
    logs = [ident_log(rig, periods=6, seed=2)]
    run = rig.run(fr.motion_run(30, seed=3))
    logs.append(LogArrays("run", fr.RATE_HZ, run["ref"].T, run["pos"].T, run["u"].T, 1, "p", fr.KP))
    est = estimate_matrix(logs, Coupling.none(6), own_effects=True)
    return logs, Coupling(est.rho, 1.0 + est.rho.sum(axis=1), "estimated", est.gravity, velocity=est.velocity,
                          pose_inertia=est.pose_inertia, estimated=True)


def test_an_oil_lag_on_one_leg_gets_its_row_back_beside_its_own_law():
    """A 20 ms oil lag on leg 2 lags its damping too, which the estimate's own law (the command's past, not the
    velocity's) cannot hold: the leg reads lighter and its whole row comes out larger. Re-estimated beside the oil
    lag's own law at its time constant (own_rows, what the diagnosis does for that candidate), it is the stand-in's
    own kinematics' again, and the other rows are left as they were."""
    from identification.diagnosis.model import FORMS
    from identification.diagnosis.own_rows import rows_beside

    rig = fr.StandIn(convention=1, coupled=True, seed=8, effects=fr.Effects(force_lag_s=np.array([0, 0.02, 0, 0, 0, 0])))
    logs, plain = estimated_with_own_effects(rig)
    own = rows_beside(logs, plain, FORMS["compressibility"], np.array([[0.02, 1.0]]), np.array([1]))
    truth = fr.leg_space_rho(rig.platform)[1]
    before, after = np.abs(plain.rho[1] - truth).max(), np.abs(own.rho[1] - truth).max()
    assert before > 0.05  # measured 0.076: the lagged leg's row, larger
    assert after < 0.3 * before and after < 0.02  # measured 0.004
    assert np.array_equal(np.delete(own.rho, 1, axis=0), np.delete(plain.rho, 1, axis=0))


@pytest.mark.parametrize("effect, params", [
    ("deadband", {"deadband_v": 0.25}),
    ("saturation", {"saturation_v": 0.4}),
])
def test_a_valve_law_on_one_leg_gets_its_row_back_beside_its_own_law(effect, params):
    """A dead-band or a saturation of the valve on leg 2 of a platform: in closed loop the leg spends long stretches
    with its command inside the band (or beyond the limit), which the estimate's linear law in the command, its steps
    included, cannot hold, so its row bends around it. Re-estimated beside the form's own law at the stand-in's
    width (own_rows) it is the stand-in's own kinematics' again."""
    from identification.diagnosis.model import FORMS
    from identification.diagnosis.own_rows import rows_beside

    (field, volts), = params.items()
    values = np.full(6, fr.U_MAX_V) if field == "saturation_v" else np.zeros(6)
    values[1] = volts
    rig = fr.StandIn(convention=1, coupled=True, seed=8, effects=fr.Effects(**{field: values}))
    logs, plain = estimated_with_own_effects(rig)
    own = rows_beside(logs, plain, FORMS[effect], np.array([[volts, volts]]), np.array([1]))
    truth = fr.leg_space_rho(rig.platform)[1]
    before, after = np.abs(plain.rho[1] - truth).max(), np.abs(own.rho[1] - truth).max()
    assert before > 0.05  # measured 0.071 (dead-band), 0.112 (saturation)
    assert after < 0.3 * before and after < 0.02  # measured 0.010, 0.004


@pytest.mark.parametrize("effect, params, field, value", [
    ("delay", [0.02], "transport_delay_s", 0.02),
    ("valve_dynamics", [50.0, 0.75], "spool_wn_rad_s", 50.0),
])
def test_a_lag_on_one_leg_gets_rows_of_its_own_at_its_lag(effect, params, field, value):
    """A delay or a spool on leg 2 of a platform: beside the form's own law at the stand-in's values (own_rows: the
    command the valve sees, delayed or through the spool), the leg's row is the stand-in's own kinematics', as close
    as the estimate's with the command's past, and the other rows are left as they were."""
    from identification.diagnosis.model import FORMS
    from identification.diagnosis.own_rows import rows_beside

    values = np.zeros(6)
    values[1] = value
    rig = fr.StandIn(convention=1, coupled=True, seed=8, effects=fr.Effects(**{field: values}))
    logs, plain = estimated_with_own_effects(rig)
    own = rows_beside(logs, plain, FORMS[effect], np.array([params]), np.array([1]))
    truth = fr.leg_space_rho(rig.platform)[1]
    assert np.abs(own.rho[1] - truth).max() < 0.03
    assert np.array_equal(np.delete(own.rho, 1, axis=0), np.delete(plain.rho, 1, axis=0))


def test_own_rows_are_kept_only_on_the_legs_they_fit_better():
    """Rows of a candidate's own on two legs, one fitting better than its first fit and one worse: the better leg
    keeps its own row and refit, the other gets the estimate's row and the first fit back (a leg's windows see its
    own row only), and the fit there is the first fit's again."""
    from identification.diagnosis.fit import FitResult, residuals
    from identification.diagnosis.model import CANDIDATES, FORMS, N_NOM
    from identification.diagnosis.own_rows import OwnRowsFit, cut, keep_better_rows, rows_beside
    from identification.diagnosis.engine import default_start, leg_local

    rig = fr.StandIn(convention=1, coupled=True, seed=8, effects=fr.Effects(force_lag_s=np.array([0, 0.02, 0, 0, 0, 0])))
    logs, plain = estimated_with_own_effects(rig)
    plan = (40, 20, 20, "motion")
    candidate = CANDIDATES["compressibility"]
    theta = np.c_[leg_local(default_start(6)[:, :4], plain)[:, :N_NOM], np.tile([0.01, 1.0], (6, 1))]
    first_windows = cut(logs, *plan[:2], plain, plan[3])
    r = residuals(first_windows, theta, candidate)
    first = FitResult(candidate, theta, np.sqrt(np.mean(r**2, axis=1)), r.shape[1])
    own_coupling = rows_beside(logs, plain, FORMS["compressibility"], np.array([[0.02, 1.0], [0.02, 1.0]]), np.array([1, 4]))
    own_theta = theta.copy()
    own_theta[[1, 4], N_NOM] = 0.02
    own_windows = cut(logs, *plan[:2], own_coupling, plan[3])
    rms = first.rms.copy()
    rms[1], rms[4] = 0.5 * first.rms[1], 2.0 * first.rms[4]  # leg 2 better beside its own row, leg 5 worse
    tried = OwnRowsFit(FitResult(candidate, own_theta, rms, r.shape[1]), own_coupling, own_windows,
                       cut(logs, plan[0], plan[2], own_coupling, plan[3]), [2, 5])
    kept = keep_better_rows(tried, first, plain, logs, logs, plan)
    assert kept.cylinders == [2]
    assert np.array_equal(kept.coupling.rho[4], plain.rho[4]) and np.array_equal(kept.coupling.rho[1], own_coupling.rho[1])
    assert np.array_equal(kept.result.theta[4], theta[4]) and kept.result.theta[1, N_NOM] == 0.02
    assert kept.result.rms[4] == pytest.approx(first.rms[4], rel=1e-9)
    assert keep_better_rows(tried, FitResult(candidate, theta, np.zeros(6), 1), plain, logs, logs, plan) is None
