"""Reports, the table command and the IR-SIM export of an episode."""

from __future__ import annotations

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
