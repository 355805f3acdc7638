"""robomimic export: one HDF5 file in robomimic's dataset layout (h5py).

One demo per expert path (its samples in arclength order), demos numbered in store order::

    data                       attrs total (samples), env_args (JSON: env_name, type, env_kwargs)
      demo_0                   attrs num_samples, path_index, world_index
        obs/sdf                float32 [T, Gy, Gx, 1] m (HWC, like robomimic's depth images)
        obs/rho                float32 [T, 1] m
        obs/prev_action        float32 [T, 2n] a_norm
        obs/pose               float32 [T, 3] (x, y, yaw) world frame
        obs/local_goal         float32 [T, 2] world frame
        next_obs/...           the same keys, one step later (the last step repeated)
        actions                float32 [T, 2n] a_norm: r_1..r_n, theta_1..theta_n
        rewards, dones         float32 [T] (0 / 1 at the last step)
    mask/train, mask/valid     demo names (bytes) of the by-world split

robomimic's ``SequenceDataset`` reads ``data/<demo>/obs/<key>``, ``next_obs``, ``actions``,
``rewards``, ``dones``, ``num_samples`` and the filter keys under ``mask``; its
``get_env_metadata_from_dataset`` reads ``data.attrs["env_args"]``. There is no simulator
behind ``env_args`` (``type`` 2, the gym type, as offline datasets use): train with rollouts
off.
"""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np

from autopath_data.dataset import export_common as ex
from autopath_data.dataset.layout import action_names
from autopath_data.dataset.reader import decode_sdf

OBS_KEYS = ("sdf", "rho", "prev_action", "pose", "local_goal")
ENV_TYPE = 2  # robomimic EnvType.GYM_TYPE


def _obs(rows: dict[str, np.ndarray], codec: dict[str, float]) -> dict[str, np.ndarray]:
    return {
        "sdf": decode_sdf(rows["sdf"], codec)[..., None],
        "rho": rows["rho"].astype(np.float32).reshape(-1, 1),
        **{k: rows[k].astype(np.float32) for k in OBS_KEYS[2:]},
    }


def _recipe_name(meta: dict[str, Any]) -> str:
    run = (meta.get("pipeline") or {}).get("run") or {}
    return str(run.get("recipe_name") or "dataset")


def export_robomimic(
    src: str | os.PathLike, out: str | os.PathLike, options=None, progress: ex.Progress = None
) -> dict[str, Any]:
    """Write the complete shards of ``src`` into the robomimic-layout HDF5 file ``out``
    (``options``: ``ExportOptions``; the SDF datasets compressed); returns the counts (demos,
    samples, train / valid demos)."""
    import h5py

    from autopath_data.dataset.reader import open_dataset

    options = options or ex.ExportOptions()
    comp = {"gzip": {"compression": "gzip", "compression_opts": 4}, "lzf": {"compression": "lzf"}}
    opts = comp.get(options.codec(("gzip", "lzf", "none")), {})
    out = ex.new_output(out, directory=False)
    ds = open_dataset(src)
    is_val = ex.valid_rows(ds, options)
    codec, meta = ds.sdf_codec, ds.metadata
    masks: dict[str, list[str]] = {"train": [], "valid": []}
    total = 0
    with h5py.File(out, "w") as f:
        data = f.create_group("data")
        for shard in ds.completed_shards():
            for path, rows in ex.shard_episodes(ds, shard):
                name = f"demo_{len(masks['train']) + len(masks['valid'])}"
                t = len(rows["rho"])
                g = data.create_group(name)
                g.attrs.update(
                    {
                        "num_samples": t,
                        "path_index": path,
                        "world_index": int(rows["world_index"][0]),
                    }
                )
                obs = _obs(rows, codec)
                nxt = np.minimum(np.arange(t) + 1, t - 1)
                for k, v in obs.items():
                    g.create_dataset(f"obs/{k}", data=v, **(opts if v.ndim > 2 else {}))
                    g.create_dataset(f"next_obs/{k}", data=v[nxt], **(opts if v.ndim > 2 else {}))
                g.create_dataset("actions", data=rows["action"].astype(np.float32))
                g.create_dataset("rewards", data=np.zeros(t, np.float32))
                g.create_dataset("dones", data=(np.arange(t) == t - 1).astype(np.float32))
                masks["valid" if is_val[rows["index"][0]] else "train"].append(name)
                total += t
            ex.step(progress)
        n = int(meta["layout"]["action_dim"]) // 2
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(
            {
                "env_name": f"AutoPath-{_recipe_name(meta)}",
                "type": ENV_TYPE,
                "env_kwargs": {
                    "canonical": meta["canonical"],
                    "action_names": action_names(n),
                    "obs_units": {"sdf": "m", "rho": "m", "prev_action": "a_norm"},
                },
            }
        )
        for key, demos in masks.items():
            f.create_dataset(f"mask/{key}", data=np.array(demos, dtype="S"))
    return {
        "demos": len(masks["train"]) + len(masks["valid"]),
        "samples": total,
        "train": len(masks["train"]),
        "valid": len(masks["valid"]),
    }
