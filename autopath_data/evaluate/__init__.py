"""Closed-loop evaluation (``autopath-eval``): does a prior trained on this data navigate?

A 2D simulator built from the package's own parts: a unicycle robot with TurtleBot2-like
limits (:mod:`.robot`), the dataset's LiDAR seeing pedestrians (:mod:`.sensor`), exact swept
collision checks with python-fcl (:mod:`.collision`), social-force pedestrians from
pysocialforce (:mod:`.crowd`), FMM reference routes with a nominal local goal (:mod:`.route`),
suites on held-out worlds (:mod:`.suites`), the methods compared (:mod:`.methods`: the online
planner, DWA, an FMM oracle), episodes, metrics, reports, pictures and an IR-SIM export.
``run_suite(load_suite_config("crowd55", method="dwa"), "runs/dwa55")`` is the library
entry point of ``autopath-eval run``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["EvalSuiteConfig", "load_suite_config", "run_episode", "run_suite"]


def __getattr__(name: str) -> Any:
    if name in ("EvalSuiteConfig", "load_suite_config"):
        from autopath_data.evaluate import config

        return getattr(config, name)
    if name == "run_episode":
        from autopath_data.evaluate.episode import run_episode

        return run_episode
    if name == "run_suite":
        from autopath_data.evaluate.runner import run_suite

        return run_suite
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
