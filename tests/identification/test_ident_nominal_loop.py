"""The default estimator through the real loop on sim_backend's NominalPlant: the plant's Eq. 19 values come back."""
import contextlib
import io

import pytest

from controller.job import run_offline
from identification.estimate import identify_record
from identification.from_log import arrays_from_log
from identification.rig_signal import build_reference
from rig.config import parse_config
from sim_backend.nominal_plant import NominalPlant

TRUE = {"expansion": (15.0, 0.58), "retraction": (13.0, 0.66)}  # Table 1 model 2


def test_oe_through_the_loop_recovers_the_nominal_plant(tmp_path):
    cfg = parse_config("[identification]\nlength_samples = 1024\n", "<test>")
    reference = build_reference(cfg, (2, 5))
    plant = NominalPlant(*TRUE["expansion"], *TRUE["retraction"], cfg.controller.kp_v_per_m, cfg, seed=2, noise_std_m=5e-5)
    with contextlib.redirect_stdout(io.StringIO()):
        result = run_offline(cfg, stroke_reference=reference.stroke_m, law="p", log_dir=str(tmp_path),
                             metadata={"signal": "tsp", "scm_period_samples": reference.period_samples,
                                       "scm_main_lead_in_samples": reference.lead_in_samples, "identify_cylinders": [2, 5]},
                             backend_options={"plant": plant})
    assert result.exit_code == 0
    arrays = arrays_from_log(result.log_path, cfg, None)
    assert arrays.cylinders == [2, 5]
    estimates = identify_record(arrays.t, arrays.ref, arrays.pos, arrays.u, arrays.kp, arrays.delay, "oe",
                                arrays.cylinders, arrays.period, arrays.lead_in)
    for est in estimates:
        for d, (wn, zeta) in TRUE.items():
            assert getattr(est, d).wn == pytest.approx(wn, rel=0.005)
            assert getattr(est, d).zeta == pytest.approx(zeta, rel=0.01)
        assert est.fit_rms_m < 1e-4
