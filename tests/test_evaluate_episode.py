"""Closed-loop episodes: corridor success for every method, unreachable = timeout,
determinism, the 2-episode smoke suite (CLI, workers), BARN score, reports."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from autopath_data.config import build
from autopath_data.errors import ConfigError
from autopath_data.evaluate.cli import main
from autopath_data.evaluate.config import load_suite_config
from autopath_data.evaluate.episode import run_episode
from autopath_data.evaluate.methods import available_methods, make_policy, planner_available
from autopath_data.evaluate.metrics import barn_score, wilson
from autopath_data.evaluate.report import choose_gifs, merge
from autopath_data.evaluate.suites import EpisodeSpec, HallConfig, eval_world_seed
from autopath_data.pipeline.plan import world_seed
from autopath_data.worlds.world import World

QUICK = ["output.pictures=false", "output.gifs=0"]


def _corridor() -> World:
    walls = [[5.0, 0.05, 10.0, 0.1, 0.0], [5.0, 1.95, 10.0, 0.1, 0.0]]
    return World((0.0, 0.0, 10.0, 2.0), boxes=walls)


def _spec(start, goal) -> EpisodeSpec:
    return EpisodeSpec(0, ("custom", 0), np.asarray(start, float), np.asarray([goal], float), 1)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    """A tiny Stage I prior (30 steps on synthetic pairs, ~2 s), as in the planner's tests."""
    if not planner_available():
        return None
    from fixtures import train_tiny_prior

    return str(train_tiny_prior(tmp_path_factory.mktemp("prior")))


# a short corridor keeps the planner methods' episodes to a few seconds
CORRIDOR = ([1.0, 1.0, 0.0], [5.0, 1.0])


@pytest.mark.parametrize("method", ["dwa", "oracle", "bern-samp", "autopath", "ng-only", "mean"])
def test_straight_empty_corridor_is_a_success(method, ckpt):
    if method not in available_methods():
        pytest.skip("autopath_data.planner is not importable")
    cfg = load_suite_config("static-dense", method=method, overrides=QUICK)
    res = run_episode(cfg, 0, make_policy(cfg, ckpt), _corridor(), _spec(*CORRIDOR))
    assert res.status == "success", res.status
    pose = res.arrays["pose"]
    t = res.arrays["t"][-1]
    assert t <= 3.5 / 0.5 + 8.0
    shield = res.arrays["shield"]
    assert shield.shape == res.arrays["feasible"].shape and not shield.any()  # nothing near
    if method in ("dwa", "oracle"):
        assert np.abs(pose[:, 1] - 1.0).max() < 0.1  # straight down the middle
        assert 3.5 / 0.5 <= t <= 3.5 / 0.5 + 3.0  # ~v_max after the acceleration


def test_the_planner_gets_the_worlds_map_for_a_social_prediction(ckpt):
    """``planner.motion.prediction = "social_force"``: each episode hands the planner the
    world's obstacle outlines as its static map; the default prediction gets none."""
    if "autopath" not in available_methods():
        pytest.skip("autopath_data.planner is not importable")
    from autopath_data.evaluate.crowd import outline_points

    world = _corridor()
    social = ["planner.motion.prediction=social_force"]
    for over, expect in ((social, outline_points(world)), ([], np.zeros((0, 2)))):
        cfg = load_suite_config("static-dense", method="autopath", overrides=[*QUICK, *over])
        policy = make_policy(cfg, ckpt)
        policy.reset(world, 0)
        np.testing.assert_array_equal(policy.planner.static_map, expect)
    assert len(outline_points(world)) > 100


@pytest.mark.parametrize("method", ["dwa", "oracle"])
def test_unreachable_goal_is_a_timeout(method):
    ring = [[8.0, 1.4, 1.0, 0.1, 0.0], [8.0, 2.6, 1.0, 0.1, 0.0],
            [7.45, 2.0, 0.1, 1.3, 0.0], [8.55, 2.0, 0.1, 1.3, 0.0]]  # fmt: skip
    world = World((0.0, 0.0, 10.0, 4.0), boxes=ring)
    cfg = load_suite_config(
        "static-dense", method=method, overrides=[*QUICK, "episode.time_limit=15"]
    )
    res = run_episode(cfg, 0, make_policy(cfg), world, _spec([1.0, 2.0, 0.0], [8.0, 2.0]))
    assert res.status == "timeout"
    assert not res.info["reachable"]
    assert res.arrays["t"][-1] == pytest.approx(15.0)


def test_episodes_are_deterministic_for_a_seed():
    if importlib.util.find_spec("pysocialforce") is None:  # importing it writes ./file.log
        pytest.skip("pysocialforce is not installed")
    cfg = load_suite_config(
        "crowd35", method="dwa", seed=3, overrides=[*QUICK, "episode.time_limit=6"]
    )
    a = run_episode(cfg, 1, make_policy(cfg))
    b = run_episode(cfg, 1, make_policy(cfg))
    assert a.status == b.status
    for k in ("pose", "cmd", "ped_xy"):
        assert np.array_equal(a.arrays[k], b.arrays[k])
    c = run_episode(
        load_suite_config(
            "crowd35", method="dwa", seed=4, overrides=[*QUICK, "episode.time_limit=6"]
        ),
        1,
        make_policy(cfg),
    )
    assert not np.array_equal(a.arrays["pose"][0], c.arrays["pose"][0])


def test_evaluation_worlds_are_not_training_worlds():
    ours = {eval_world_seed(0, w) for w in range(200)}
    train = {world_seed(0, w) for w in range(2000)}
    assert not ours & train and len(ours) == 200


def _strip(m):
    return {k: v for k, v in m.items() if k not in ("wall_s", "planner_ms")}


def test_smoke_suite_cli_and_workers(tmp_path, capsys):
    """The 2-episode smoke suite through the CLI, with 2 workers and in-process: the same
    numbers; a summary, pictures, a GIF, a table."""
    method = "dwa"
    base = ["run", "--suite", "static-dense", "--method", method, "--episodes", "2",
            "--seed", "5", "--no-progress", "--set", "episode.time_limit=10"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "w2"), "--workers", "2", "--gifs", "1"]) == 0
    assert main([*base, "--out", str(tmp_path / "w1"), "--no-pictures", "--json"]) == 0
    out = capsys.readouterr().out
    js = json.loads(out.strip().splitlines()[-1])
    assert js["metrics"]["episodes"] == 2
    s1 = json.loads((tmp_path / "w1" / "summary.json").read_text())
    s2 = json.loads((tmp_path / "w2" / "summary.json").read_text())
    assert [_strip(e) for e in s1["episodes"]] == [_strip(e) for e in s2["episodes"]]
    assert (tmp_path / "w2" / "pictures" / "00000.png").stat().st_size > 1000
    assert len(list((tmp_path / "w2" / "gifs").glob("*.gif"))) == 1
    assert (tmp_path / "w2" / "summary.md").read_text().startswith("# static-dense")
    table = merge([tmp_path / "w1", tmp_path / "w2"])
    assert table.count(f"| static-dense | {method} |") == 2
    # a second run into the same directory needs --resume or --overwrite
    assert main([*base, "--out", str(tmp_path / "w1")]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "w1"), "--resume"]) == 0  # nothing left to do


def test_in_process_episodes_use_one_torch_thread_like_a_worker(monkeypatch):
    """workers = 1 runs episodes in this process with one torch thread, as each worker has, so
    the prior's sums (and a chaotic episode) do not depend on --workers; restored after."""
    import torch

    from autopath_data.evaluate import runner

    seen = []

    def fake(cfg, index, ckpt, out):
        seen.append(torch.get_num_threads())
        raise LookupError("stop here")

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        monkeypatch.setattr(runner, "run_one", fake)
        cfg = load_suite_config("static-dense", method="bern-samp", episodes=2, overrides=QUICK)
        with pytest.raises(LookupError):
            runner.run_suite(cfg, progress=False)
        assert seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert main(["run", "--method", "nope", "--out", str(tmp_path)]) == 2
    assert main(["run", "--out", str(tmp_path / "x"), "--set", "robot.v_max=-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("autopath-eval: error: robot.v_max")
    assert main(["run", "--out", str(tmp_path / "y"), "--set", "crowd.nope=1"]) == 2
    assert "crowd.nope: unknown key" in capsys.readouterr().err
    # backing off needs a robot that may drive backwards that fast
    back = ["--set", "planner.motion.back_off=0.3", "--set", "robot.v_min=-0.2"]
    out = tmp_path / "b"
    assert main(["run", "--method", "bern-samp", "--out", str(out), "--no-progress", *back]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("autopath-eval: error: planner.motion.back_off: 0.3 m/s")
    assert not out.exists()
    bad = ["--set", "planner.nope=1"]  # a bad planner key is refused before the run is made
    assert main(["run", "--method", "bern-samp", "--out", str(out), "--no-progress", *bad]) == 2
    assert "planner.nope: unknown key" in capsys.readouterr().err
    assert not out.exists()
    if not planner_available():
        assert (
            main(["run", "--method", "autopath", "--out", str(tmp_path / "z"), "--ckpt", "c"]) == 2
        )


def test_settings_errors_name_the_field_and_the_allowed_range():
    def error(*overrides: str) -> str:
        with pytest.raises(ConfigError) as e:
            load_suite_config("static-dense", overrides=overrides)
        return str(e.value)

    assert error("robot.v_max=-1") == "robot.v_max: must be in (0, 10] m/s, got -1"
    assert error("episode.waypoints=1.5") == "episode.waypoints: expected an integer, got 1.5"
    assert error("dwa.w_goal=2000") == "dwa.w_goal: must be in [0, 1000], got 2000"
    assert error("crowd.speed_max=0.2") == "crowd.speed_max: must be in [0.3, 10] m/s, got 0.2"
    assert error("seed=-1") == "seed: must be in [0, 9_223_372_036_854_775_808), got -1"
    assert error("method=nope").startswith("method: must be one of ['autopath', 'mean'")
    with pytest.raises(ConfigError, match=r"world.params.pillar_max: must be in \[0.3, 5\] m"):
        build(HallConfig, {"pillar_max": 0.2}, "world.params")  # below pillar_min


def test_barn_score_and_wilson():
    assert barn_score(True, 10.0, 5.0) == pytest.approx(5.0 / 20.0)  # clipped up to 4 t_opt
    assert barn_score(True, 30.0, 5.0) == pytest.approx(5.0 / 30.0)
    assert barn_score(True, 100.0, 5.0) == pytest.approx(5.0 / 40.0)  # clipped down to 8 t_opt
    assert barn_score(False, 30.0, 5.0) == 0.0
    lo, hi = wilson(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.7225, abs=1e-3)  # the textbook value
    assert choose_gifs([{"index": i, "success": i != 3} for i in range(6)], 2) == [0, 3]


def test_barn_episode_uses_the_challenge_setup():
    cfg = load_suite_config("barn", method="oracle", overrides=[*QUICK, "episode.time_limit=3"])
    res = run_episode(cfg, 0, make_policy(cfg))
    assert np.allclose(res.arrays["start"], [-2.25, 3.0, 1.57])
    assert np.allclose(res.arrays["waypoints"], [[-2.25, 13.0]])
    assert cfg.episode.goal_tol == 1.0


def test_planner_smoke_suite_with_a_tiny_checkpoint(tmp_path, ckpt):
    """2 short episodes of the planner (AutoPath with the tiny prior) through the library
    entry point: it runs, times its cycles and writes its summary."""
    if ckpt is None:
        pytest.skip("autopath_data.planner is not importable")
    from autopath_data.evaluate.runner import run_suite

    cfg = load_suite_config(
        "static-dense", method="autopath", episodes=2,
        overrides=[*QUICK, "episode.time_limit=2"],
    )  # fmt: skip
    s = run_suite(cfg, tmp_path / "ap", ckpt=ckpt, progress=False)
    assert s["metrics"]["episodes"] == 2 and s["metrics"]["planner_ms"] > 0
    assert (tmp_path / "ap" / "episodes" / "00001.npz").exists()


def test_a_world_without_the_episode_shape_is_replaced():
    """static-dense, seed 0: world 30 has no waypoints 6-10 m apart in its main free component
    (the suite failed on it). The suite takes its first replacement seed, lays the episode out
    there, and leaves every other world as it was (world 0 keeps its attempt-0 seed)."""
    from autopath_data.evaluate.suites import build_world, episode_spec, world_key

    cfg = load_suite_config("static-dense", method="dwa", episodes=31, seed=0)
    assert world_key(cfg, 0)[1] == eval_world_seed(0, 0)
    fam, seed = world_key(cfg, 30)
    assert seed != eval_world_seed(0, 30)
    assert seed in {eval_world_seed(0, 30, a) for a in range(1, 8)}
    world = build_world(cfg, 30)
    spec = episode_spec(cfg, 30, world)
    assert spec.world == (fam, seed) == (world.family, world.seed)
    d = np.hypot(*np.diff(np.vstack([spec.start[:2], spec.waypoints]), axis=0).T)
    assert np.all((d >= 6.0 - 1e-9) & (d <= 10.0 + 1e-9))


def test_replanner_triggers_on_offset_and_stall_at_most_once_per_period():
    from autopath_data.evaluate.config import RouteConfig
    from autopath_data.evaluate.route import Replanner, Route

    cfg = RouteConfig(replan_offset=0.5, replan_stall=5.0, stall_distance=0.25, replan_period=1.0)
    route = Route(np.array([[0.0, 0.0], [10.0, 0.0]]))
    rp = Replanner(cfg)
    route.project([0.5, 0.6])  # 0.6 m beside the route
    assert route.offset == pytest.approx(0.6)
    assert rp.due(0.5, route) is None  # within the first period
    assert rp.due(1.0, route) == "offset"
    rp.restart(1.0, route.progress)
    route.project([0.6, 0.1])
    assert [rp.due(t, route) for t in (2.0, 5.9)] == [None, None]
    assert rp.due(6.0, route) == "stall"  # 5 s with 0.1 m of progress
    rp.restart(6.0, route.progress)
    for k in range(1, 60):  # 0.3 m/s along the route: never stalls, never off
        route.project([0.6 + 0.03 * k, 0.0])
        assert rp.due(6.0 + 0.1 * k, route) is None


class _Veer:
    """Drives at 0.4 m/s turning left for 3 s (about 0.7 m off a straight route), then follows
    the oracle (a test policy)."""

    name = "veer"

    def __init__(self, cfg):
        self.oracle = make_policy(cfg)

    def reset(self, world, seed):
        self.oracle.reset(world, seed)

    def act(self, obs):
        from autopath_data.evaluate.methods import Command

        if obs.t < 3.0:
            return Command(0.4, 0.5)
        return self.oracle.act(obs)


def test_a_robot_off_its_route_gets_a_new_route_from_where_it_is():
    cfg = load_suite_config("static-dense", method="oracle", overrides=QUICK)
    world = World((0.0, 0.0, 10.0, 4.0))
    res = run_episode(cfg, 0, _Veer(cfg), world, _spec([1.0, 1.0, 0.0], [8.0, 1.0]))
    assert res.status == "success"
    whys = [w for _, w in res.info["replans"]]
    assert whys and whys[0] == "offset"
    t0 = res.info["replans"][0][0]
    k = int(round(t0 / cfg.robot.dt))
    new = res.arrays["routes"][1]
    assert np.allclose(new[0], res.arrays["pose"][k, :2])  # planned from the robot's position
    never = [*QUICK, "route.replan_offset=0", "route.replan_stall=0"]
    off = load_suite_config("static-dense", method="oracle", overrides=never)
    res2 = run_episode(off, 0, _Veer(off), world, _spec([1.0, 1.0, 0.0], [8.0, 1.0]))
    assert res2.info["replans"] == [] and len(res2.arrays["routes"]) == 1


def test_line_of_sight_local_goal_is_the_farthest_visible_route_point():
    """A route bending round the corner (4, 3) of a 2 x 2 m box: the rho = 3 m point (4.5,
    3.5) is hidden behind the corner for a 0.2 m disc at (3, 2). By hand, the segment from
    (3, 2) to (3 + u, 3.5) passes the corner at 0.2 m when 0.96 u^2 - 3 u + 2.16 = 0, u =
    1.125: the local goal is the route point nearest (4.125, 3.5) on the 5 cm grid."""
    from autopath_data.evaluate.config import RouteConfig
    from autopath_data.evaluate.route import Route, RoutePlanner

    world = World((0.0, 0.0, 10.0, 6.0), boxes=[[5.0, 2.0, 2.0, 2.0, 0.0]])
    planner = RoutePlanner(world, 0.2, RouteConfig())
    pts = np.array([[3.0, 2.0], [3.0, 3.5], [7.0, 3.5], [7.0, 2.0]])
    assert Route(pts).local_goal([3.0, 2.0], 3.0) == pytest.approx([4.5, 3.5])
    goal = Route(pts).local_goal([3.0, 2.0], 3.0, planner.sees)
    assert goal[1] == pytest.approx(3.5) and 4.075 <= goal[0] <= 4.175
    u = goal[0] - 3.0
    corner = abs(1.5 - u) / np.hypot(u, 1.5)  # the corner's distance to the segment
    assert corner >= 0.2 - 0.01
    # in the open, the rho point itself
    open_pts = np.array([[1.0, 5.0], [9.0, 5.0]])
    assert Route(open_pts).local_goal([1.0, 5.0], 3.0, planner.sees) == pytest.approx([4.0, 5.0])
    # nothing visible (the robot inside the box's reach): the rho point
    inside = np.array([[3.9, 2.0], [3.9, 0.0]])
    assert Route(inside).local_goal([3.9, 2.0], 1.0, planner.sees) == pytest.approx([3.9, 1.0])
