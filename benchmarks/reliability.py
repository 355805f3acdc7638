"""Re-run the reliability probes of docs/reliability.md on this checkout and print the table.

    python benchmarks/reliability.py [--only NAME ...] [--keep DIR]

Every probe is what a careless or hostile user would do, run with the installed console
scripts (``autopath-gen``, ``autopath-data``) in a scratch folder, with real processes and real
signals. Each row: the probe, the command, and what happened (exit status, wall seconds, peak
memory of the command from ``/usr/bin/time`` where it matters, the first line of stderr, and the
check that decides pass / FAIL). Exit status 1 if any probe failed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

BIN = Path(sys.executable).parent
GEN, DATA = str(BIN / "autopath-gen"), str(BIN / "autopath-data")

TINY = """
description = "reliability probe recipe"
[world]
family = "random_dense"
resolution = 0.05
[world.params]
size = 4.0
density = 0.12
[run]
seed = 3
paths_per_shard = 12
paths_per_world = 24
starts_per_goal = 6
[footprint]
kind = "disc"
radius = 0.15
[queries]
min_distance = 0.8
max_distance = 5.0
[solver]
chain = ["fmm"]
[canonical]
poses_per_path = 2
[canonical.lidar]
resolution_deg = 1.0
"""

ROWS: list[tuple[str, str, str, bool]] = []


def sh(cmd: list[str], cwd: Path, timeout: float = 300, env: dict | None = None) -> dict:
    """Run under /usr/bin/time: exit status, wall s, peak RSS MB, stderr's first line."""
    t0 = time.perf_counter()
    tf = cwd / ".time"
    full = ["/usr/bin/time", "-q", "-o", str(tf), "-f", "%M", *cmd]
    try:
        r = subprocess.run(full, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
        code, out, err = r.returncode, r.stdout, r.stderr
    except subprocess.TimeoutExpired:
        code, out, err = "timeout", "", ""
    wall = time.perf_counter() - t0
    try:
        rss = int(tf.read_text().split()[-1]) / 1024
    except (OSError, ValueError, IndexError):
        rss = float("nan")
    lines = [ln for ln in err.splitlines() if ln.strip()]
    return {"code": code, "wall": wall, "mb": rss, "err": lines, "out": out}


def first(r: dict) -> str:
    return r["err"][0] if r["err"] else "(no stderr)"


def short(msg: str, root: Path) -> str:
    return msg.replace(str(root) + "/", "").replace(str(root), ".")[:160]


def row(probe: str, cmd: str, result: str, ok: bool) -> None:
    ROWS.append((probe, cmd, result, ok))
    print(f"[{'ok' if ok else 'FAIL'}] {probe}: {result}", flush=True)


def one_line_2(r: dict) -> bool:
    return r["code"] == 2 and len(r["err"]) == 1 and "Traceback" not in r["err"][0]


def gen(root: Path, *args: str) -> list[str]:
    return [GEN, "run", str(root / "tiny.toml"), "--no-progress", *args]


def wait_for(pred: Callable[[], bool], timeout: float = 120) -> bool:
    end = time.time() + timeout
    while time.time() < end:
        if pred():
            return True
        time.sleep(0.01)
    return False


def children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out |= {int(c) for c in (task / "children").read_text().split()}
        except OSError:
            pass
    return out


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def markers(ds: Path) -> dict[str, int]:
    m = ds / "manifest"
    return {n: (m / n).stat().st_mtime_ns for n in os.listdir(m)} if m.is_dir() else {}


# ------------------------------------------------------------------ store ownership
def p_url_user_files(root: Path) -> None:
    u = root / "u"
    (u / "docs").mkdir(parents=True)
    (u / "notes.txt").write_text("thesis")
    for extra in ([], ["--overwrite"], ["--resume"]):
        r = sh(gen(root, "--paths", "100", "--out", f"local://{u}", "--workers", "1", *extra), root)
        kept = (u / "notes.txt").read_text() == "thesis" and sorted(os.listdir(u)) == [
            "docs",
            "notes.txt",
        ]
        row(
            f"fsspec URL over user files {' '.join(extra) or '(fresh)'}",
            f"autopath-gen run tiny --paths 100 --out local://$PWD/u {' '.join(extra)}",
            f"exit {r['code']}, files kept: {kept}; {short(first(r), root)}",
            one_line_2(r) and kept,
        )


def p_memory_url(root: Path) -> None:
    code = textwrap.dedent(
        f"""
        import fsspec, sys
        from autopath_data.pipeline.cli import main
        fs = fsspec.filesystem("memory"); fs.pipe("/u/notes.txt", b"thesis")
        rc = main(["run", {str(root / "tiny.toml")!r}, "--paths", "12", "--out", "memory://u",
                   "--overwrite", "--no-progress"])
        sys.exit(rc if fs.cat("/u/notes.txt") == b"thesis" else 99)
        """
    )
    r = sh([sys.executable, "-c", code], root)
    row(
        "memory:// URL over user files --overwrite",
        "main(['run', tiny, '--out', 'memory://u', '--overwrite']) with memory://u/notes.txt",
        f"exit {r['code']} (99 = file lost); {short(first(r), root)}",
        one_line_2(r),
    )


def p_out_is_file(root: Path) -> None:
    (root / "afile").write_text("keep")
    r = sh(gen(root, "--paths", "12", "--out", "afile"), root)
    row(
        "--out names an existing file",
        "autopath-gen run tiny --paths 12 --out afile",
        f"exit {r['code']}; {short(first(r), root)}",
        one_line_2(r) and (root / "afile").read_text() == "keep",
    )


# ------------------------------------------------------------------ one writer
def _start(root: Path, out: Path, paths: int, workers: int) -> subprocess.Popen:
    return subprocess.Popen(
        gen(root, "--paths", str(paths), "--out", str(out), "--workers", str(workers)),
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def p_concurrent(root: Path) -> None:
    out = root / "held"
    a = _start(root, out, 480, 1)
    wait_for(lambda: (out / "zarr.json").exists() and (out / "autopath.lock").exists())
    for extra in (["--overwrite", "--seed", "6"], [], ["--resume"]):
        r = sh(gen(root, "--paths", "480", "--out", str(out), *extra), root)
        row(
            f"second run on a held store {' '.join(extra) or '(fresh)'}",
            f"A: autopath-gen run tiny --paths 480 --out held &; B: ... {' '.join(extra)}",
            f"B exit {r['code']}; {short(first(r), root)}",
            one_line_2(r) and "in use by run" in first(r) and f"pid {a.pid}" in first(r),
        )
    _, err = a.communicate(timeout=600)
    meta = json.loads((out / "zarr.json").read_text())["attributes"]["autopath"]
    runs = {
        json.loads((out / "manifest" / n).read_text()).get("run_id")
        for n in os.listdir(out / "manifest")
        if n.startswith(("shard-", "world-"))
    }
    row(
        "the holder A after those attempts",
        "(same)",
        f"A exit {a.returncode}, seed {meta['recipe']['run']['seed']}, finalized "
        f"{meta['finalized']}, marker run ids = root run id: {runs == {meta['run_id']}}",
        a.returncode == 0 and runs == {meta["run_id"]} and meta["recipe"]["run"]["seed"] == 3,
    )


def p_two_fresh(root: Path) -> None:
    out = root / "race"
    ps = [_start(root, out, 24, 1) for _ in range(2)]
    res = [(p.wait(timeout=600), p.stderr.read().strip()) for p in ps]
    codes = sorted(c for c, _ in res)
    loser = next((e for c, e in res if c == 2), "")
    row(
        "two fresh runs started together",
        "autopath-gen run tiny --paths 24 --out race & (twice)",
        f"exits {codes}; loser: {short(loser.splitlines()[0] if loser else '-', root)}",
        codes == [0, 2] and loser.count("\n") == 0 and "Traceback" not in loser,
    )


# ------------------------------------------------------------------ signals
def p_signal(root: Path, sig: int, expect: int) -> None:
    out = root / f"sig{sig}"
    p = _start(root, out, 60, 2)
    wait_for(lambda: any(n.startswith("shard-") for n in markers(out)))
    kids = children(p.pid)
    p.send_signal(sig)
    p.communicate(timeout=120)
    gone = wait_for(lambda: not any(alive(k) for k in kids), timeout=5)
    before = markers(out)
    time.sleep(2)
    quiet = markers(out) == before
    r = sh(gen(root, "--paths", "60", "--out", str(out), "--resume"), root)
    row(
        f"kill -{signal.Signals(sig).name[3:]} of the driver (2 workers)",
        f"autopath-gen run tiny --paths 60 --workers 2 & kill -{signal.Signals(sig).name[3:]}",
        f"exit {p.returncode}; {len(kids)} children ended: {gone}; markers after exit: "
        f"{'none' if quiet else 'WRITTEN'}; lease released: "
        f"{not (out / 'autopath.lock').exists()}; --resume exit {r['code']}",
        p.returncode == expect and gone and quiet and r["code"] == 0,
    )
    return out


def p_kill9(root: Path, reference: Path) -> None:
    out = root / "k9"
    p = _start(root, out, 60, 2)
    wait_for(lambda: any(n.startswith("shard-") for n in markers(out)))
    kids = children(p.pid)
    p.send_signal(signal.SIGKILL)
    p.wait()
    gone = wait_for(lambda: not any(alive(k) for k in kids), timeout=10)
    before = markers(out)
    time.sleep(2)
    quiet = markers(out) == before
    r1 = sh(gen(root, "--paths", "60", "--out", str(out), "--resume"), root)
    r2 = sh(gen(root, "--paths", "60", "--out", str(out), "--resume", "--break-lease"), root)
    same = _same_arrays(reference, out)
    row(
        "kill -9 of the driver, then --resume",
        "autopath-gen run tiny --paths 60 --workers 2 & kill -9; ... --resume [--break-lease]",
        f"workers ended: {gone}; markers after: {'none' if quiet else 'WRITTEN'}; --resume exit "
        f"{r1['code']} (...{short(first(r1), root)[-95:]}); with --break-lease exit {r2['code']}; "
        f"arrays = uninterrupted run: {same}",
        gone and quiet and r1["code"] == 2 and r2["code"] == 0 and same,
    )


def _same_arrays(a: Path, b: Path) -> bool:
    import numpy as np
    import zarr

    def walk(g, prefix, out):
        for name, child in g.members():
            if isinstance(child, zarr.Array):
                out[prefix + name] = child[...]
            else:
                walk(child, prefix + name + "/", out)
        return out

    xa = walk(zarr.open_group(str(a), mode="r"), "", {})
    xb = walk(zarr.open_group(str(b), mode="r"), "", {})
    return set(xa) == set(xb) and all(np.array_equal(xa[k], xb[k]) for k in xa)


# ------------------------------------------------------------------ readers
def _loader_probe(root: Path, ds: Path, name: str, cmd: str, code: str, want: str) -> None:
    r = sh([sys.executable, "-c", code.replace("DS", repr(str(ds)))], root)
    msg = (r["err"] or ["(nothing)"])[-1]
    row(name, cmd, f"exit {r['code']}; {short(msg, root)}", r["code"] != 0 and want in msg)


LOAD = (
    "from autopath_data.dataset.torch_data import AutoPathIterableDataset, AutoPathLoader\n"
    "from autopath_data import open_dataset\n"
    "n = 0\n"
    "for b in AutoPathLoader(AutoPathIterableDataset(open_dataset(DS), batch_size=64, seed=0)):\n"
    "    n += len(b['rho'])\n"
    "print(n)\n"
)


def p_loader(root: Path, reference: Path) -> None:
    d1 = root / "no-shard"
    shutil.copytree(reference, d1)
    shard = d1 / "samples" / "sdf" / "c" / "1" / "0" / "0"  # the shard file of shard 1
    shard.unlink()
    _loader_probe(
        root,
        d1,
        "loader: one sdf shard file deleted",
        "rm samples/sdf/c/1/0/0; loader",
        LOAD,
        "DatasetError",
    )
    d2 = root / "flip"
    shutil.copytree(reference, d2)
    f = sorted((d2 / "samples" / "sdf" / "c").iterdir())[0] / "0" / "0"
    b = bytearray(f.read_bytes())
    b[len(b) // 3] ^= 0xFF
    f.write_bytes(bytes(b))
    _loader_probe(
        root,
        d2,
        "loader: one byte flipped inside an sdf chunk",
        "flip byte; loader",
        LOAD,
        "DatasetError",
    )
    d3 = root / "unfinal"
    shutil.copytree(reference, d3)
    z = json.loads((d3 / "zarr.json").read_text())
    z["attributes"]["autopath"]["finalized"] = False
    (d3 / "zarr.json").write_text(json.dumps(z))
    (d3 / "manifest" / "shard-000003.json").unlink()
    _loader_probe(
        root, d3, "loader: store never finalized", "finalized=false; loader", LOAD, "finalized"
    )
    d4 = root / "garbled"
    shutil.copytree(reference, d4)
    m = d4 / "manifest" / "shard-000001.json"
    mk = json.loads(m.read_text())
    mk["index"] = 7000
    m.write_text(json.dumps(mk))
    r = sh([DATA, "validate", str(d4)], root)
    row(
        "validate: marker index garbled (7000)",
        "autopath-data validate garbled",
        f"exit {r['code']}; {short(first(r), root)}",
        r["code"] in (1, 2)
        and "Traceback" not in "\n".join(r["err"])
        and "IndexError" not in "\n".join(r["err"]),
    )
    r = sh([DATA, "validate", str(d3)], root)
    row(
        "validate: store never finalized",
        "autopath-data validate unfinal",
        f"exit {r['code']}; {short(first(r), root)}",
        r["code"] == 2 and "not finalized" in "\n".join(r["err"] + [r["out"]]),
    )


def p_huge_meta(root: Path, reference: Path) -> None:
    d = root / "huge"
    shutil.copytree(reference, d)
    z = json.loads((d / "zarr.json").read_text())
    z["attributes"]["autopath"]["layout"]["n_shards"] = 10**12
    z["attributes"]["autopath"]["counts"]["shards"] = 10**12
    (d / "zarr.json").write_text(json.dumps(z))
    for sub in ("validate", "info"):
        r = sh([DATA, sub, str(d)], root, timeout=60)
        row(
            f"{sub}: root metadata claims 10^12 shards",
            f"autopath-data {sub} huge",
            f"exit {r['code']}, {r['wall']:.1f} s, {r['mb']:.0f} MB; {short(first(r), root)}",
            one_line_2(r) and r["wall"] < 10 and r["mb"] < 400,
        )


# ------------------------------------------------------------------ bounded inputs
def p_bounds(root: Path) -> None:
    for extra, name in (
        (["--set", "world.resolution=inf"], "world.resolution=inf"),
        (["--set", "run.oversample=inf"], "run.oversample=inf"),
        (["--set", "canonical.poses_per_path=1000000000"], "canonical.poses_per_path=1e9"),
        (["--paths", "1000000000000000"], "--paths 10^15"),
    ):
        args = gen(
            root,
            "--out",
            str(root / "b"),
            *(["--paths", "12"] if extra[0] != "--paths" else []),
            *extra,
        )
        r = sh(args, root, timeout=60)
        row(
            name,
            f"autopath-gen run tiny ... {' '.join(extra)}",
            f"exit {r['code']}, {r['wall']:.1f} s; {short(first(r), root)}",
            one_line_2(r) and r["wall"] < 20 and not (root / "b").exists(),
        )


def p_maps(root: Path) -> None:
    from PIL import Image

    Image.new("L", (8, 5), 255).save(root / "m.pgm")
    (root / "m.yaml").write_text(
        "image: m.pgm\nresolution: 100\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    r = sh([DATA, "world", "rosmap", "--set", f"path={root / 'm.yaml'}", "--out", "w1"], root, 60)
    row(
        "ROS map, resolution 100, 40 pixels",
        "autopath-data world rosmap --set path=m.yaml",
        f"exit {r['code']}, {r['wall']:.1f} s, {r['mb']:.0f} MB; {short(first(r), root)}",
        one_line_2(r) and r["mb"] < 1000,
    )
    Image.new("1", (13000, 13000), 1).save(root / "big.png", optimize=True)
    (root / "big.yaml").write_text(
        "image: big.png\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    kb = (root / "big.png").stat().st_size / 1024
    r = sh([DATA, "world", "rosmap", "--set", f"path={root / 'big.yaml'}", "--out", "w2"], root, 60)
    row(
        f"ROS map, 13000x13000 PNG ({kb:.0f} KB)",
        "autopath-data world rosmap --set path=big.yaml",
        f"exit {r['code']}, {r['wall']:.1f} s, {r['mb']:.0f} MB; {short(first(r), root)}",
        one_line_2(r) and r["mb"] < 1000,
    )


# ------------------------------------------------------------------ one-line errors
def p_errors(root: Path, reference: Path) -> None:
    (root / "bin.toml").write_bytes(bytes(range(256)) * 4)
    r = sh([GEN, "run", "bin.toml", "--paths", "4", "--out", "x1"], root)
    row(
        "binary recipe file",
        "autopath-gen run bin.toml --paths 4 --out x1",
        f"exit {r['code']}; {short(first(r), root)}",
        one_line_2(r),
    )
    r = sh([DATA, "show", str(reference), "--index", "0", "--out", "missing_dir/x.png"], root)
    row(
        "show --out into a missing folder",
        "autopath-data show ref --out missing_dir/x.png",
        f"exit {r['code']}; {short(first(r), root)}",
        one_line_2(r),
    )
    (root / "paper").mkdir()
    r = sh(
        [
            GEN,
            "run",
            "paper",
            "--paths",
            "4",
            "--out",
            "x2",
            "--set",
            "run.paths_per_shard=4",
            "--set",
            "run.paths_per_world=4",
            "--workers",
            "1",
            "--no-progress",
        ],
        root,
        600,
    )
    row(
        "`paper` with a folder named paper in the cwd",
        "mkdir paper; autopath-gen run paper --paths 4 --out x2",
        f"exit {r['code']}; {short(first(r) if r['code'] else 'ran the packaged recipe', root)}",
        r["code"] == 0,
    )


PROBES = {
    "ownership": lambda root, ref: (
        p_url_user_files(root),
        p_memory_url(root),
        p_out_is_file(root),
    ),
    "writers": lambda root, ref: (p_concurrent(root), p_two_fresh(root)),
    "signals": lambda root, ref: (
        p_signal(root, signal.SIGTERM, 143),
        p_signal(root, signal.SIGHUP, 129),
        p_kill9(root, ref),
    ),
    "loader": lambda root, ref: (p_loader(root, ref), p_huge_meta(root, ref)),
    "bounds": lambda root, ref: (p_bounds(root), p_maps(root)),
    "errors": lambda root, ref: p_errors(root, ref),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", choices=sorted(PROBES), default=None)
    ap.add_argument("--keep", default=None, help="scratch folder to keep (default: a temp dir)")
    args = ap.parse_args()
    root = Path(args.keep or tempfile.mkdtemp(prefix="autopath-probes-")).resolve()
    root.mkdir(parents=True, exist_ok=True)
    (root / "tiny.toml").write_text(TINY)
    ref = root / "reference"
    if not ref.exists():
        r = sh(gen(root, "--paths", "60", "--out", str(ref), "--workers", "1"), root, 600)
        assert r["code"] == 0, r
    for name in args.only or PROBES:
        PROBES[name](root, ref)
    print("\n| probe | command | result |\n|---|---|---|")
    for probe, cmd, result, ok in ROWS:
        res = result.replace("|", "/")
        print(f"| {probe} | `{cmd}` | {'' if ok else '**FAIL** '}{res} |")
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)
    return 0 if all(ok for *_, ok in ROWS) else 1


if __name__ == "__main__":
    sys.exit(main())
