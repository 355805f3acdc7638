"""SolverChain: fcl-validated fallthrough, unreachable pre-check, per-solver stats."""

from __future__ import annotations

import numpy as np
import pytest

from autopath_data.errors import ConfigError
from autopath_data.solvers.base import OK, PlanBatch, path_length
from autopath_data.solvers.chain import SolverChain
from autopath_data.solvers.fmm import FmmSolver
from autopath_data.solvers.ompl_solver import OmplConfig, OmplSolver
from autopath_data.solvers.registry import SOLVERS, make_solver
from autopath_data.worlds.collision import FclScene, PathValidator, check_path
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World

DISC = Footprint(radius=0.2)


class _ThroughObstacles:
    """Fault injection: returns the straight segment, colliding whenever an obstacle is between."""

    name = "straight"

    def plan(self, world, starts, goals, footprint) -> PlanBatch:
        b = PlanBatch.empty(self.name, len(starts))
        for q in range(len(starts)):
            b.paths[q] = np.stack([starts[q], goals[q]])
            b.status[q] = OK
            b.cost[q] = b.length[q] = float(np.linalg.norm(goals[q] - starts[q]))
        return b


@pytest.fixture(scope="module")
def world() -> World:
    wall = np.array([[2.0, 0.0, 0.2, 4.0, 0.0]])  # splits y < 2 at x = 2; open above
    return World(
        bounds=(0, 0, 4, 4), boxes=wall, circles=np.array([[2.0, 3.0, 0.3]]), resolution=0.04
    )


def test_fallthrough_keeps_only_validated_paths(world: World) -> None:
    starts = np.array([[0.6, 0.6], [0.6, 3.6], [1.0, 1.0], [0.5, 0.5]])
    goals = np.array([[3.4, 0.6], [1.4, 3.6], [3.0, 1.0], [0.5, 0.5]])
    starts[3] = [2.0, 1.0]  # inside the wall
    chain = SolverChain([_ThroughObstacles(), FmmSolver()], PathValidator)
    b = chain.plan(world, starts, goals, DISC)
    idx = b.extra["solver_index"]
    assert list(b.status) == [OK, OK, OK, "unreachable"]
    assert list(idx) == [1, 0, 1, -1]  # the clear segment is kept from the faulty solver
    per = b.extra["per_solver"]
    assert per[0]["attempted"] == 3 and per[0]["valid"] == 1
    assert per[1]["attempted"] == 2 and per[1]["valid"] == 2
    scene = FclScene.from_world(world)
    for q in np.nonzero(b.ok)[0]:
        p = b.paths[q]
        assert not check_path(scene, p, DISC).collision
        assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= 0.05 + 1e-9
        assert b.length[q] == pytest.approx(path_length(p))
        assert np.isfinite(b.cost[q]) and b.min_clearance[q] >= 0
    assert "start not free" in b.reason[3] and len(b.paths[3]) == 0


def test_invalid_paths_are_not_handed_on_without_fallback_invalid(world: World) -> None:
    """``fallback_invalid=False``: a path that fails the fcl check leaves its query INVALID
    (the next solver never sees it); a query the first solver cannot plan still goes on."""
    starts = np.array([[0.6, 0.6], [0.6, 3.6], [1.0, 1.0]])
    goals = np.array([[3.4, 0.6], [1.4, 3.6], [3.0, 1.0]])

    class _Partial(_ThroughObstacles):  # plans the first two, gives up on the third
        def plan(self, world, starts, goals, footprint) -> PlanBatch:
            b = super().plan(world, starts, goals, footprint)
            b.status[2], b.paths[2] = "not_converged", np.zeros((0, 2))
            return b

    chain = SolverChain([_Partial(), FmmSolver()], PathValidator, fallback_invalid=False)
    b = chain.plan(world, starts, goals, DISC)
    assert list(b.status) == ["invalid", OK, OK]
    assert list(b.extra["solver_index"]) == [-1, 0, 1]
    assert b.extra["per_solver"][1]["attempted"] == 1  # only the unplanned query went on
    assert "straight: invalid: collision" in b.reason[0] and len(b.paths[0]) == 0
    default = SolverChain([_Partial(), FmmSolver()], PathValidator).plan(world, starts, goals, DISC)
    assert list(default.extra["solver_index"]) == [1, 0, 1]  # as before: handed on


def test_all_invalid_reported_with_reasons(world: World) -> None:
    starts = np.array([[0.6, 0.6]])
    goals = np.array([[3.4, 0.6]])
    b = SolverChain([_ThroughObstacles()], PathValidator).plan(world, starts, goals, DISC)
    assert b.status[0] == "invalid" and "straight: invalid: collision" in b.reason[0]
    assert b.extra["solver_index"][0] == -1 and len(b.paths[0]) == 0


def test_statuses_are_str_enum_members(world: World) -> None:
    import json

    from autopath_data.solvers.base import Status

    starts = np.array([[0.6, 0.6], [2.0, 1.0]])  # the second start is inside the wall
    goals = np.array([[3.4, 0.6], [3.4, 0.6]])
    b = SolverChain([_ThroughObstacles()], PathValidator).plan(world, starts, goals, DISC)
    assert [type(s) for s in b.status] == [Status, Status]
    assert list(b.status) == [Status.INVALID, Status.UNREACHABLE] == ["invalid", "unreachable"]
    assert json.dumps(list(b.status)) == '["invalid", "unreachable"]'
    assert f"{b.status[1]}" == str(b.status[1]) == "unreachable" and OK == "ok"
    assert (PlanBatch.empty("x", 2).status == "not_run").all()


def test_different_components_unreachable() -> None:
    wall = np.array([[2.0, 2.0, 0.2, 4.2, 0.0]])
    w = World(bounds=(0, 0, 4, 4), boxes=wall, resolution=0.05)
    fmm = FmmSolver()
    b = SolverChain([fmm], lambda wd, fp: PathValidator(wd, fp)).plan(
        w, np.array([[0.8, 1.0]]), np.array([[3.2, 3.0]]), DISC
    )
    assert b.status[0] == "unreachable" and "different free components" in b.reason[0]
    assert b.extra["per_solver"][0]["attempted"] == 0


def test_fmm_then_ompl_chain(world: World) -> None:
    starts = np.array([[0.6, 0.6], [3.4, 3.5]])
    goals = np.array([[3.4, 0.6], [0.6, 0.8]])
    chain = SolverChain([FmmSolver(), OmplSolver(OmplConfig(iterations=5000))])
    b = chain.plan(world, starts, goals, DISC)
    assert b.ok.all() and (b.extra["solver_index"] == 0).all()
    assert b.extra["per_solver"][1]["attempted"] == 0


def test_progress_reaches_solvers_that_take_it(world: World) -> None:
    # A solver without a progress keyword still runs; FMM and OMPL report (phase, done,
    # total) rising to total; the arrays are those of a plan without a callback.
    starts = np.array([[0.6, 0.6], [0.6, 3.6], [1.0, 1.0]])
    goals = np.array([[3.4, 0.6], [1.4, 3.6], [3.0, 1.0]])
    seen: list[tuple[str, int, int]] = []
    solvers = [_ThroughObstacles(), FmmSolver(), OmplSolver(OmplConfig(iterations=5000))]
    chain = SolverChain(solvers, PathValidator)
    b = chain.plan(world, starts, goals, DISC, progress=lambda *a: seen.append(a))
    ref = SolverChain(solvers, PathValidator).plan(world, starts, goals, DISC)
    assert {p for p, _, _ in seen} == {"fmm"}  # OMPL is not reached: FMM solves the rest
    assert seen[0] == ("fmm", 0, 2) and seen[-1] == ("fmm", 2, 2)  # two unique goals left
    assert all(d <= t for _, d, t in seen)
    for q in range(len(starts)):
        np.testing.assert_array_equal(b.paths[q], ref.paths[q])
    ompl = SolverChain([OmplSolver(OmplConfig(iterations=5000))], PathValidator)
    seen.clear()

    def broken(*a):
        seen.append(a)
        raise RuntimeError("progress display gone")

    assert ompl.plan(world, starts[:2], goals[:2], DISC, progress=broken).ok.all()
    assert seen == [("ompl", 0, 2)]  # switched off after its first exception


def test_registry() -> None:
    assert {"fmm", "ompl", "neural"} <= set(SOLVERS)
    s = make_solver("ompl", {"planner": "BITstar", "iterations": 2000}, "solver.ompl")
    assert isinstance(s, OmplSolver) and s.config.planner == "BITstar"
    with pytest.raises(ConfigError, match="solver.chain"):
        make_solver("astar", {})
    with pytest.raises(ConfigError, match="solver.fmm.step"):
        make_solver("fmm", {"step": "big"}, "solver.fmm")
