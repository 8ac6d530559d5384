"""Warm start: a second fit on a changed agent set reuses the previous basis."""

from __future__ import annotations

import numpy as np
import pytest
from solver_cases import partial_agents, random_model

from solver import JointIRLDetector
from solver.highs import map_basis
from solver.program import ProgramOptions, build_program


@pytest.fixture
def data(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P = random_model(rng, m=4, n=12)
    pis, _ = partial_agents(rng, P, 70, n_anomalous=14, visit_prob=0.6)
    first = pis[:60]
    second = np.vstack([pis[3:60], pis[60:63]])  # 3 agents left, 3 arrived
    return P, first, second


def test_warm_start_reaches_cold_objective_in_fewer_iterations(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    P, first, second = data
    cold = JointIRLDetector.paper(solver="simplex").fit(P, second)
    det = JointIRLDetector.paper(solver="simplex", warm_start=True)
    det.fit(P, first)
    assert det.solve_.warm_start is False  # nothing to start from yet
    det.fit(P, second)
    assert det.solve_.status == "optimal" and det.solve_.warm_start is True
    assert det.solve_.objective == pytest.approx(cold.solve_.objective, rel=1e-6)
    assert det.solve_.iterations < cold.solve_.iterations / 2
    np.testing.assert_allclose(det.scores_, cold.scores_, atol=1e-5)


def test_unchanged_program_needs_no_iterations(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    P, first, _ = data
    det = JointIRLDetector.paper(solver="simplex", warm_start=True).fit(P, first)
    objective = det.solve_.objective
    det.fit(P, first, sample_weight=np.full(len(first), 2.0))  # other inputs, the same program
    assert not det.solve_.cached
    assert det.solve_.warm_start is True and det.solve_.iterations == 0
    assert det.solve_.objective == pytest.approx(objective, rel=1e-9)


def test_the_same_inputs_again_are_answered_from_the_last_fit(
    data: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    P, first, second = data
    det = JointIRLDetector.paper(solver="benders", warm_start=True).fit(P, first)
    r0, labels, solve = det.r0_, det.labels_, det.solve_
    det.fit(P, first.copy())
    assert det.solve_.cached and det.solve_.rounds == 0 and det.solve_.iterations == 0
    assert det.solve_.objective == solve.objective and det.solve_.agents == solve.agents
    assert det.r0_ is r0 and det.labels_ is labels
    det.threshold = 0.5  # a setting changed: fitted again
    det.fit(P, first)
    assert not det.solve_.cached
    changed = first.copy()
    changed[0, np.flatnonzero(changed[0] >= 0)[0]] = -1  # one agent saw one state fewer
    det.fit(P, changed)
    assert not det.solve_.cached and det.solve_.objective != pytest.approx(solve.objective)
    cold = JointIRLDetector.paper(solver="benders")  # without warm_start: fitted every time
    cold.fit(P, first).fit(P, first)
    assert not cold.solve_.cached and cold.solve_.rounds > 0


def test_cold_detector_never_reports_warm(data: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    P, first, _ = data
    det = JointIRLDetector.paper(solver="simplex")
    det.fit(P, first)
    det.fit(P, first)
    assert det.solve_.warm_start is False and det.solve_.iterations > 0


def test_map_basis_carries_blocks_by_key(data: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    P, first, second = data
    opts = ProgramOptions(form="partial", distance="linf")
    old = build_program(P, first, np.ones(len(first)), opts)
    new = build_program(P, second, np.ones(len(second)), opts)
    cols = np.arange(old.A.shape[1]) % 4  # a recognisable (invalid) status pattern
    rows = np.arange(old.A.shape[0]) % 4
    new_cols, new_rows = map_basis(old, (cols, rows), new)
    # block 0 of the new program is block 3 of the old one
    for fam in ("V", "R", "x", "slack"):
        a, b = new.layout.starts(fam)[:2]
        c, d = old.layout.starts(fam)[3:5]
        np.testing.assert_array_equal(new_cols[a:b], cols[c:d])
    for fam, starts in new.rows.starts.items():
        a, b = starts[:2]
        c, d = old.rows.starts[fam][3:5]
        np.testing.assert_array_equal(new_rows[a:b], rows[c:d])
    # the arrivals (last three blocks) start basic in their rows, nonbasic in their columns
    tail = new.rows.starts["bellman"][-4]
    assert np.all(new_rows[tail : new.rows.starts["bellman"][-1]] == 1)
    v0 = new.layout.starts("V")[-4]
    assert np.all(new_cols[v0 : new.layout.starts("V")[-1]] == 0)  # at the lower bound 0


def test_warm_session_survives_a_change_of_model(rng: np.random.Generator) -> None:
    det = JointIRLDetector.paper(solver="simplex", warm_start=True)
    P1 = random_model(rng, m=3, n=6)
    det.fit(P1, partial_agents(rng, P1, 12, n_anomalous=2)[0])
    P2 = random_model(rng, m=4, n=9)  # other states and actions: the basis cannot carry over
    pis, _ = partial_agents(rng, P2, 12, n_anomalous=2)
    det.fit(P2, pis)
    assert det.solve_.status == "optimal" and det.solve_.warm_start is False
    cold = JointIRLDetector.paper(solver="simplex").fit(P2, pis)
    assert det.solve_.objective == pytest.approx(cold.solve_.objective, rel=1e-6)


def test_failed_warm_start_falls_back_to_cold(
    data: tuple[np.ndarray, np.ndarray, np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    import solver.highs as highs

    P, first, second = data
    det = JointIRLDetector.paper(warm_start=True).fit(P, first)
    real_run = highs._run
    budgets: list[float] = []

    def flaky_run(h: object, lp: object, time_limit_s: float) -> object:
        budgets.append(time_limit_s)
        status, values, info = real_run(h, lp, time_limit_s)  # type: ignore[arg-type]
        # the warm attempt (first call) "hits its time cap"
        return ("time_limit", None, info) if len(budgets) == 1 else (status, values, info)

    monkeypatch.setattr(highs, "_run", flaky_run)
    det.fit(P, second)
    assert len(budgets) == 2 and budgets[0] <= budgets[1]  # the warm try was capped
    assert det.solve_.status == "optimal" and det.solve_.warm_start is False
    cold = JointIRLDetector.paper().fit(P, second)
    assert det.solve_.objective == pytest.approx(cold.solve_.objective, rel=1e-6)


def test_a_kept_basis_goes_back_as_it_is_and_a_short_one_is_completed(
    rng: np.random.Generator,
) -> None:
    import scipy.sparse as sp

    from solver.highs import LPHandle

    m, n = 60, 40
    A = sp.random(m, n, density=0.1, random_state=1, format="csc")
    act = A @ rng.random(n)
    args = (rng.random(n), A, act - 1, act + 1, np.zeros(n), np.full(n, 2.0))
    first = LPHandle(*args)
    ref = first.run()
    basis = first.basis()
    assert basis is not None
    kept = LPHandle(*args)
    assert kept.is_complete(*basis)  # one basic per row: HiGHS takes it without completing it
    assert kept.set_basis(*basis)
    again = kept.run()
    assert again.iterations == 0 and again.objective == pytest.approx(ref.objective, abs=1e-12)
    cols, rows = basis[0].copy(), basis[1].copy()
    rows[int(np.flatnonzero(rows == 1)[0])] = 0  # one basic variable short: HiGHS completes it
    short = LPHandle(*args)
    assert not short.is_complete(cols, rows)
    assert short.set_basis(cols, rows)
    assert short.run().objective == pytest.approx(ref.objective, abs=1e-9)
