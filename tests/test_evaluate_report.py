"""Reports, the table command and the IR-SIM export of an episode."""

from __future__ import annotations

import json

import pytest
import yaml

from autopath_data.evaluate.cli import main
from autopath_data.evaluate.config import load_suite_config
from autopath_data.evaluate.irsim import export_episode, export_from_run


def test_irsim_export_of_a_crowd_episode(tmp_path):
    cfg = load_suite_config("crowd35", method="dwa", seed=2)
    path = export_episode(cfg, 0, tmp_path / "crowd.yaml")
    doc = yaml.safe_load(path.read_text())
    assert doc["world"]["width"] == 20.0 and doc["world"]["height"] == 10.0
    assert doc["world"]["step_time"] == 0.1
    robots = doc["robot"]
    assert len(robots) == 1 + 35
    r = robots[0]
    assert r["kinematics"]["name"] == "diff" and r["shape"] == {"name": "circle", "radius": 0.2}
    assert r["vel_max"] == [0.5, 2.0] and r["sensors"][0]["number"] == 1080
    assert all(p["behavior"]["name"] == "sfm" for p in robots[1:])
    kinds = {o["shape"]["name"] for o in doc["obstacle"]}
    assert {"rectangle"} <= kinds


def test_irsim_scenario_loads_in_irsim(tmp_path, monkeypatch):
    irsim = __import__("pytest").importorskip("irsim")
    import matplotlib

    matplotlib.use("Agg")
    cfg = load_suite_config("static-dense", method="dwa", seed=1)
    path = export_episode(cfg, 0, tmp_path / "static.yaml")
    monkeypatch.chdir(tmp_path)
    env = irsim.make(str(path), display=False)
    try:
        assert len(env.obstacle_list) == len(yaml.safe_load(path.read_text())["obstacle"])
        env.step()
    finally:
        env.end(0) if hasattr(env, "end") else None


def test_table_and_export_from_a_run(tmp_path, capsys):
    base = ["run", "--suite", "static-dense", "--method", "oracle", "--episodes", "1",
            "--no-progress", "--no-pictures", "--gifs", "0",
            "--set", "episode.time_limit=4"]  # fmt: skip
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    assert main([*base, "--out", str(tmp_path / "b"), "--seed", "1"]) == 0
    capsys.readouterr()
    assert (
        main(["table", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "t.md")])
        == 0
    )
    out = capsys.readouterr().out
    assert out.count("| static-dense | oracle |") == 2 and (tmp_path / "t.md").exists()
    assert main(["table", str(tmp_path / "nope")]) == 2
    y = export_from_run(tmp_path / "a", 0, tmp_path / "a0.yaml")
    assert yaml.safe_load(y.read_text())["robot"][0]["state"]
    assert (
        main(
            [
                "irsim",
                "--run",
                str(tmp_path / "a"),
                "--episode",
                "5",
                "--out",
                str(tmp_path / "x.yaml"),
            ]
        )
        == 2
    )
    assert main(["methods", "--json"]) == 0


def _summary(path, method, seed, outcomes, worlds=None):
    """A run directory holding only a summary.json with these episode outcomes."""
    path.mkdir(parents=True)
    world = {**{i: 100 + i for i in range(len(outcomes))}, **(worlds or {})}
    eps = [{"index": i, "success": bool(ok), "world": {"family": "hall", "seed": world[i]}}
           for i, ok in enumerate(outcomes)]  # fmt: skip
    (path / "summary.json").write_text(
        json.dumps({"suite": "crowd55", "method": method, "seed": seed, "episodes": eps})
    )
    return path


def test_compare_pairs_episodes_and_tests_the_discordant_ones(tmp_path, capsys):
    """Two seeds per side, pooled: 8 A-only and 15 B-only successes among 60 episodes; the
    p-value is scipy's exact binomial test of 8 in 23 at 1/2."""
    from scipy.stats import binomtest

    from autopath_data.evaluate.report import compare, mcnemar_p

    a0 = [1] * 20 + [1] * 8 + [0] * 2  # seed 0: 20 both, 8 A only, 2 neither
    b0 = [1] * 20 + [0] * 8 + [0] * 2
    a1 = [1] * 10 + [0] * 15 + [0] * 5  # seed 1: 10 both, 15 B only, 5 neither
    b1 = [1] * 10 + [1] * 15 + [0] * 5
    a = [_summary(tmp_path / "a0", "autopath", 0, a0), _summary(tmp_path / "a1", "autopath", 1, a1)]
    b = [_summary(tmp_path / "b1", "dwa", 1, b1), _summary(tmp_path / "b0", "dwa", 0, b0)]
    r = compare(a, b)
    assert (r["episodes"], r["both"], r["a_only"], r["b_only"], r["neither"]) == (60, 30, 8, 15, 7)
    assert r["a"]["SR"] == 38 / 60 and r["b"]["SR"] == 45 / 60 and r["seeds"] == [0, 1]
    assert r["mcnemar_p"] == pytest.approx(binomtest(8, 23, 0.5).pvalue, rel=1e-12)
    assert mcnemar_p(0, 0) == 1.0 and mcnemar_p(5, 5) == 1.0
    assert main(["compare", "--a", *map(str, a), "--b", *map(str, b), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["b_only"] == 15
    assert main(["compare", "--a", *map(str, a), "--b", *map(str, b)]) == 0
    assert "A only 8, B only 15" in capsys.readouterr().out


def test_compare_refuses_unpaired_or_other_world_episodes(tmp_path, capsys):
    a = _summary(tmp_path / "a", "autopath", 0, [1, 1, 0])
    short = _summary(tmp_path / "b", "dwa", 0, [1, 1])
    other = _summary(tmp_path / "c", "dwa", 0, [1, 1, 0], worlds={2: 7})
    assert main(["compare", "--a", str(a), "--b", str(short)]) == 2
    assert "episode 2 of crowd55 seed 0 is only in side A" in capsys.readouterr().err
    assert main(["compare", "--a", str(a), "--b", str(other)]) == 2
    assert "ran other worlds" in capsys.readouterr().err
    assert main(["compare", "--a", str(a), str(a), "--b", str(other)]) == 2
    assert "in two runs of the same side" in capsys.readouterr().err
