"""A run directory's episode records: ``episodes/NNNNN.npz`` (arrays) and ``NNNNN.json``
(metrics, spec, info; written last, so its presence marks the episode finished)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from autopath_data.evaluate.config import EvalSuiteConfig, config_from_dict
from autopath_data.evaluate.episode import EpisodeResult

MARKER = "run.json"  # a run directory's marker: config, digest, checkpoint


def load_run(out: Path) -> tuple[EvalSuiteConfig, str | None]:
    """A run directory's resolved config and checkpoint (its ``run.json``): an episode is a
    function of them, so ``run_episode`` with a policy made from them repeats it."""
    doc = json.loads((Path(out) / MARKER).read_text())
    return config_from_dict(doc["config"]), doc.get("ckpt")


def episode_name(index: int) -> str:
    """The file stem of episode ``index``."""
    return f"{index:05d}"


def save_episode(out: Path, res: EpisodeResult, metrics: dict[str, Any]) -> None:
    """Write an episode's npz then its json (the json marks it finished)."""
    ep = out / "episodes"
    ep.mkdir(parents=True, exist_ok=True)
    name = episode_name(res.spec.index)
    a = dict(res.arrays)
    routes = a.pop("routes")
    for i, r in enumerate(routes):
        a[f"route_{i}"] = np.asarray(r)
    tmp = ep / f"{name}.tmp.npz"
    np.savez_compressed(tmp, **a)
    os.replace(tmp, ep / f"{name}.npz")
    doc = {"metrics": metrics, "spec": res.spec.to_dict(), "info": res.info}
    tmpj = ep / f"{name}.json.tmp"
    tmpj.write_text(json.dumps(doc, indent=1, default=float))
    os.replace(tmpj, ep / f"{name}.json")


def load_arrays(out: Path, index: int) -> dict[str, Any]:
    """An episode's arrays back from its npz (``routes`` as a list)."""
    with np.load(Path(out) / "episodes" / f"{episode_name(index)}.npz") as z:
        a = {k: z[k] for k in z.files}
    keys = sorted((k for k in a if k.startswith("route_")), key=lambda k: int(k[6:]))
    a["routes"] = [a.pop(k) for k in keys]
    return a
