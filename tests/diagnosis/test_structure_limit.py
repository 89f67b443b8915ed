"""An estimated coupling that does not fit the rig hides no gap: `unexplained`, not `none` (engine.structure_floor)."""
from __future__ import annotations

import numpy as np
import pytest

from identification.diagnosis import engine
from identification.diagnosis.coupling import Coupling
from identification.diagnosis.fit import FitResult
from identification.diagnosis.model import CANDIDATES, N_NOM


def diagnosis_where_every_candidate_leaves(left_m: float, floor_m: float = 1e-4) -> engine.Diagnosis:
    """Six cylinders, an estimated coupling, a refit and every candidate leaving `left_m` on each cylinder."""
    n = 6
    theta = np.zeros((n, N_NOM))
    refit = FitResult(None, theta, np.full(n, left_m), 4000)
    fits = {name: FitResult(c, np.c_[theta, np.zeros((n, c.k))], np.full(n, left_m), 4000)
            for name, c in CANDIDATES.items()}
    coupling = Coupling(np.full((n, n), 0.1) - 0.1 * np.eye(n), np.ones(n), "estimated", estimated=True)
    held = {"nominal": np.full(n, 1.5 * left_m), "refit": np.full(n, 1.5 * left_m),
            **{name: np.full(n, 1.5 * left_m) for name in fits}}
    return engine.Diagnosis(effect="none", cylinders=[], direction="none", holdout_name="hold", holdout_is_split=False,
                            cylinder_ids=tuple(range(1, n + 1)), nominal_theta=theta, refit=refit, fits=fits,
                            floor=np.full(n, floor_m), sigma=np.full(n, 2.4e-5), fit_gap=np.full(n, left_m),
                            holdout=held, floor_holdout=np.full(n, floor_m), coupling=coupling)


@pytest.fixture(autouse=True)
def no_windows(monkeypatch):
    monkeypatch.setattr(engine, "per_cylinder_gaps", lambda diag: [])


def decided(left_m: float) -> engine.Diagnosis:
    """The choice of diagnosis_where_every_candidate_leaves(left_m), its floor raised to the structure's limit first."""
    diag = diagnosis_where_every_candidate_leaves(left_m)
    settings = engine.Settings(progress=False)
    engine.structure_floor(diag, settings)
    engine.decide(diag, settings)
    return diag


def test_a_coupled_model_ten_noise_floors_off_on_every_cylinder_is_unexplained_not_none():
    diag = decided(1e-3)
    assert diag.structure_ratio == pytest.approx(10.0)
    assert diag.effect == "unexplained" and diag.cylinders == [1, 2, 3, 4, 5, 6]
    assert any("not understood" in note for note in diag.notes)


def test_a_coupled_model_near_its_noise_floor_still_answers_none():
    diag = decided(1.5e-4)
    assert diag.structure_ratio == pytest.approx(1.5)
    assert diag.effect == "none" and diag.cylinders == []
