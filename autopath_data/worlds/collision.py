"""Independent path collision check with python-fcl (never reads the SDF grid).

The 2D world is modelled exactly in 3D: every obstacle is a vertical prism of height
``height`` (m) centred on z = 0 (circles: ``fcl.Cylinder``; boxes: ``fcl.Box`` turned about z;
polygons: extruded triangles as ``fcl.Convex``), and the robot lies in the z = 0 plane inside
that slab. A 3D shape meets a prism exactly when its z = 0 slice (its 2D shape) meets the
prism's cross-section, so collisions and distances are those of the 2D geometry.

Sweeps. A disc of radius r swept along a segment is a 2D stadium, the z = 0 slice of an
``fcl.Capsule`` lying along the segment: the disc check is exact for the whole path. A box is
checked at densely resampled poses (``spacing`` m, yaw interpolated on the shortest arc), each
box grown on every side by ``margin = step/2 + R*dyaw/2`` (R: its circumscribed radius), which
covers the motion between neighbouring poses: the box check is conservative by at most
``margin`` (reported in ``PathCheck.sweep_margin``).

Broadphase: obstacles are cut into pieces with tight bounding circles (long boxes into
squarish sub-boxes, polygons into triangles); the pairs (robot piece, obstacle piece) whose
bounding geometry overlaps (exact capsule/circle distance in numpy) go to fcl's narrowphase,
which decides. ``broadphase="fcl"`` instead registers the robot pieces in an
``fcl.DynamicAABBTreeCollisionManager`` and collides it with the scene's manager (slower;
used for meshes' cross-checks and tests).

Indices: ``PathCheck.first_index`` is the index of the first colliding *segment* of the
original path (segment i joins points i and i+1; for a one-point path, 0 is the point), so
``path[: first_index + 1]`` is collision-free; -1 when there is no collision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import fcl
import numba as nb
import numpy as np

from autopath_data.config import check
from autopath_data.errors import ConfigError
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.primitives import ear_clip
from autopath_data.worlds.world import World

_S2 = math.sqrt(0.5)
_COLLIDE_REQ = fcl.CollisionRequest(gjk_solver_type=fcl.GJKSolverType.GST_LIBCCD)
_DIST_REQ = fcl.DistanceRequest(gjk_solver_type=fcl.GJKSolverType.GST_INDEP)
_SIGNED_REQ = fcl.DistanceRequest(
    enable_signed_distance=True, gjk_solver_type=fcl.GJKSolverType.GST_INDEP
)
# Distances are computed from a thin capsule (radius _THIN) along the segment, minus the rest
# of the radius: GJK distance between two round shapes converges poorly (errors ~1 cm seen),
# a near-segment against a prism is accurate to ~1e-4 m.
_THIN = 1e-4
_ROBOT_BOX_HEIGHT = 0.1
_MAX_PIECE_ASPECT = 2.0
# PathValidator.check_free: allowed reach past the bounds margin (m), above float32 rounding
# of stored world coordinates (~1e-6 m at 10 m).
BOUNDS_TOL = 1e-5


@dataclass(frozen=True)
class PathCheck:
    """Result of one path check.

    ``collision``: the swept footprint meets an obstacle. ``first_index``: first colliding
    segment of the original path, -1 if none (see module docstring). ``min_clearance`` (m):
    distance from the swept footprint to the nearest obstacle when asked for
    (``clearance=True``), <= 0 when colliding (minus the penetration depth of the first
    contact found); NaN when not
    computed; ``inf`` in an empty scene. ``n_checked``: robot pieces (capsules or boxes) swept.
    ``n_narrow``: fcl narrowphase calls made. ``sweep_margin`` (m): growth of each box (0 for a
    disc, whose sweep is exact).
    """

    collision: bool
    first_index: int
    min_clearance: float
    n_checked: int
    n_narrow: int = 0
    sweep_margin: float = 0.0


def _quat_z(yaw: np.ndarray) -> np.ndarray:
    """Quaternions [N, 4] (w, x, y, z) of rotations by ``yaw`` about z."""
    q = np.zeros((len(yaw), 4))
    q[:, 0] = np.cos(0.5 * yaw)
    q[:, 3] = np.sin(0.5 * yaw)
    return q


def _convex_prism(tri: np.ndarray, height: float) -> fcl.Convex:
    """An ``fcl.Convex`` prism over a counter-clockwise convex polygon ``tri[M, 2]``."""
    m = len(tri)
    h = 0.5 * height
    verts = np.concatenate([np.c_[tri, np.full(m, -h)], np.c_[tri, np.full(m, h)]])
    faces: list[int] = [m, *range(m - 1, -1, -1), m, *range(m, 2 * m)]
    for i in range(m):
        j = (i + 1) % m
        faces += [4, i, j, m + j, m + i]
    return fcl.Convex(verts, 2 + m, faces)


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _is_convex(p: np.ndarray) -> bool:
    e = np.roll(p, -1, 0) - p
    cross = e[:, 0] * np.roll(e, -1, 0)[:, 1] - e[:, 1] * np.roll(e, -1, 0)[:, 0]
    return bool(np.all(cross >= -1e-12))


def triangulate(poly: np.ndarray) -> list[np.ndarray]:
    """Ear-clipping triangulation of a simple polygon [M, 2] into CCW triangles [3, 2]."""
    p = np.asarray(poly, dtype=np.float64)
    if _signed_area(p) < 0:
        p = p[::-1]
    return [p[t] for t in ear_clip(p) if abs(_signed_area(p[t])) > 1e-15]


class FclScene:
    """Static fcl obstacles of a world (or a mesh) with bounding circles for the broadphase.

    ``pieces``: ``fcl.CollisionObject`` list; ``circles[K, 3]``: each piece's bounding circle
    (x, y, R) in m; ``owner[K]``: the world primitive each piece comes from (circles, then
    boxes, then polygons, as in ``World``); ``manager``: an ``fcl.DynamicAABBTreeCollisionManager``
    holding every piece. ``height`` (m): z extent of the prisms; ``z``: robot plane height.
    """

    def __init__(
        self,
        pieces: list[Any],
        circles: np.ndarray,
        owner: np.ndarray,
        height: float,
        z: float = 0.0,
        surface_only: bool = False,
    ):
        self.pieces = pieces
        self.circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        self.owner = np.asarray(owner, dtype=np.int64)
        self.height = float(height)
        self.z = float(z)
        self.surface_only = surface_only
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        if pieces:
            self.manager.registerObjects(pieces)
        self.manager.setup()
        self._geom_index = {id(o): k for k, o in enumerate(pieces)}

    def __len__(self) -> int:
        return len(self.pieces)

    @classmethod
    def from_world(cls, world: World, height: float = 1.0) -> FclScene:
        """Prisms of ``height`` m for every primitive of ``world`` (exact geometry, no grid)."""
        return cls.from_primitives(world.circles, world.boxes, world.polygons, height)

    @classmethod
    def from_primitives(
        cls,
        circles: np.ndarray | None = None,
        boxes: np.ndarray | None = None,
        polygons: list[np.ndarray] | None = None,
        height: float = 1.0,
    ) -> FclScene:
        """Prisms from ``circles[K, 3]``, ``boxes[K, 5]``, ``polygons`` as in :class:`World`."""
        check(height > 0, "height", f"must be > 0 m, got {height}")
        circles = (
            np.zeros((0, 3))
            if circles is None
            else np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        )
        boxes = (
            np.zeros((0, 5))
            if boxes is None
            else np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
        )
        polygons = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in (polygons or [])]
        pieces, circ, owner = [], [], []
        k = 0
        for x, y, r in circles:
            pieces.append(
                fcl.CollisionObject(
                    fcl.Cylinder(float(r), height), fcl.Transform(np.array([x, y, 0.0]))
                )
            )
            circ.append((x, y, r))
            owner.append(k)
            k += 1
        for x, y, length, width, yaw in boxes:
            along = np.array([math.cos(yaw), math.sin(yaw)])
            across = np.array([-along[1], along[0]])
            long_side, short_side, axis = (
                (length, width, along) if length >= width else (width, length, across)
            )
            n = max(1, math.ceil(long_side / (_MAX_PIECE_ASPECT * short_side) - 1e-9))
            seg = long_side / n
            sl, sw = (seg, width) if length >= width else (length, seg)
            q = _quat_z(np.array([yaw]))[0]
            for i in range(n):
                c = np.array([x, y]) + axis * (-0.5 * long_side + (i + 0.5) * seg)
                pieces.append(
                    fcl.CollisionObject(
                        fcl.Box(sl, sw, height), fcl.Transform(q, np.array([c[0], c[1], 0.0]))
                    )
                )
                circ.append((c[0], c[1], 0.5 * math.hypot(sl, sw)))
                owner.append(k)
            k += 1
        for poly in polygons:
            p = poly if _signed_area(poly) > 0 else poly[::-1]
            parts = [p] if _is_convex(p) else triangulate(p)
            for part in parts:
                c = part.mean(0)
                pieces.append(
                    fcl.CollisionObject(
                        _convex_prism(part - c, height), fcl.Transform(np.array([c[0], c[1], 0.0]))
                    )
                )
                circ.append((c[0], c[1], float(np.hypot(*(part - c).T).max())))
                owner.append(k)
            k += 1
        return cls(pieces, np.array(circ).reshape(-1, 3), np.array(owner), height)

    @classmethod
    def from_mesh(cls, mesh: Any, z: float | None = None, split: bool = True) -> FclScene:
        """A scene from a ``trimesh.Trimesh`` (``fcl.BVHModel`` per connected component).

        The robot moves in the plane ``z`` (default: the middle of the mesh's z range). Mesh
        collision is surface-based: a robot wholly inside a closed mesh is not reported.
        """
        parts = mesh.split(only_watertight=False) if split else [mesh]
        if len(parts) == 0:
            parts = [mesh]
        pieces, circ = [], []
        for part in parts:
            v = np.asarray(part.vertices, dtype=np.float64)
            f = np.asarray(part.faces, dtype=np.int64)
            if len(f) == 0:
                continue
            bvh = fcl.BVHModel()
            bvh.beginModel(len(v), len(f))
            bvh.addSubModel(v, f)
            bvh.endModel()
            pieces.append(fcl.CollisionObject(bvh, fcl.Transform()))
            lo, hi = v[:, :2].min(0), v[:, :2].max(0)
            c = 0.5 * (lo + hi)
            circ.append((c[0], c[1], float(np.hypot(*(v[:, :2] - c).T).max())))
        bounds = np.asarray(mesh.bounds, dtype=np.float64)
        zz = 0.5 * (bounds[0, 2] + bounds[1, 2]) if z is None else float(z)
        height = float(bounds[1, 2] - bounds[0, 2])
        return cls(
            pieces,
            np.array(circ).reshape(-1, 3),
            np.arange(len(pieces)),
            height,
            z=zz,
            surface_only=True,
        )


# ----------------------------------------------------------------------------- robot pieces
def _as_path(path: np.ndarray) -> np.ndarray:
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or len(p) == 0:
        raise ConfigError(
            "path", f"must be [M, 2] points or [M, 3] poses with M >= 1, got shape {p.shape}"
        )
    if not np.all(np.isfinite(p)):
        raise ConfigError("path", "must be finite (found NaN or Inf)")
    return p


@nb.njit(cache=True)
def _seg_point_dist(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance [S, K] from segments a[S,2]-b[S,2] to points c[K,2] (compiled; the operations
    of the numpy broadcast it replaced, so the same bits)."""
    out = np.empty((a.shape[0], c.shape[0]))
    for s in range(a.shape[0]):
        dx, dy = b[s, 0] - a[s, 0], b[s, 1] - a[s, 1]
        dd = max(dx * dx + dy * dy, 1e-300)
        for k in range(c.shape[0]):
            w0, w1 = c[k, 0] - a[s, 0], c[k, 1] - a[s, 1]
            t = min(max((w0 * dx + w1 * dy) / dd, 0.0), 1.0)
            out[s, k] = math.hypot(w0 - t * dx, w1 - t * dy)
    return out


def _box_poses(path: np.ndarray, footprint: Footprint, spacing: float):
    """Resampled poses [N, 3], their original segment index [N] and the sweep margin (m)."""
    p = path
    if p.shape[1] == 2:
        d = np.diff(p, axis=0)
        if len(d) == 0:
            yaw = np.zeros(1)
        else:
            seg_yaw = np.arctan2(d[:, 1], d[:, 0])
            # tangent at a vertex: mean direction of its two segments
            yaw = np.empty(len(p))
            yaw[0], yaw[-1] = seg_yaw[0], seg_yaw[-1]
            if len(p) > 2:
                u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)[:, None]
                m = u[:-1] + u[1:]
                yaw[1:-1] = np.where(
                    np.hypot(m[:, 0], m[:, 1]) > 1e-9, np.arctan2(m[:, 1], m[:, 0]), seg_yaw[1:]
                )
        p = np.c_[p, yaw]
    yaw = p[:, 2] + footprint.yaw
    r_circ = footprint.circumscribed_radius
    if len(p) == 1:
        return np.c_[p[:, :2], yaw], np.zeros(1, dtype=np.int64), 0.0
    dxy = np.diff(p[:, :2], axis=0)
    seg_len = np.hypot(dxy[:, 0], dxy[:, 1])
    dyaw = (np.diff(yaw) + np.pi) % (2 * np.pi) - np.pi
    n = np.maximum(np.ceil(np.maximum(seg_len, r_circ * np.abs(dyaw)) / spacing), 1).astype(
        np.int64
    )
    seg = np.repeat(np.arange(len(n)), n)
    start = np.cumsum(n) - n
    t = (np.arange(n.sum()) - np.repeat(start, n)) / np.repeat(n, n)
    xy = p[seg, :2] + t[:, None] * dxy[seg]
    yy = yaw[seg] + t * dyaw[seg]
    poses = np.concatenate([np.c_[xy, yy], [[p[-1, 0], p[-1, 1], yaw[-1]]]])
    seg = np.concatenate([seg, [len(n) - 1]])
    margin = float(np.max(0.5 * seg_len / n + 0.5 * r_circ * np.abs(dyaw) / n))
    return poses, seg, margin


class _Robot:
    """Robot pieces of one path: centres/segments for the broadphase, fcl objects on demand."""

    def __init__(
        self, scene: FclScene, path: np.ndarray, footprint: Footprint, spacing: float | None
    ):
        self.scene = scene
        self.disc = footprint.kind == "disc"
        z = scene.z
        if self.disc:
            r = footprint.radius
            if not scene.surface_only and r >= 0.5 * scene.height:
                raise ConfigError(
                    "height",
                    f"scene height {scene.height} m must exceed the disc's diameter {2 * r} m",
                )
            pts = path[:, :2]
            if len(pts) == 1:
                pts = np.concatenate([pts, pts])
            self.a, self.b = pts[:-1], pts[1:]
            self.seg = np.arange(len(self.a))
            self.reach = r  # robot piece = segment swept by this radius
            self.margin = 0.0
            self.mid = 0.5 * (self.a + self.b)
            self.r = r
        else:
            sp = spacing if spacing is not None else min(0.02, 0.25 * footprint.inscribed_radius)
            check(sp > 0, "spacing", f"must be > 0 m, got {sp}")
            poses, self.seg, self.margin = _box_poses(path, footprint, sp)
            self.a = self.b = self.mid = poses[:, :2]
            self.quat = _quat_z(poses[:, 2])
            self.reach = 0.5 * math.hypot(
                footprint.length + 2 * self.margin, footprint.width + 2 * self.margin
            )
            self.geom = fcl.Box(
                footprint.length + 2 * self.margin,
                footprint.width + 2 * self.margin,
                _ROBOT_BOX_HEIGHT,
            )
        self.z = z
        self._objs: dict[tuple[int, bool], Any] = {}

    def __len__(self) -> int:
        return len(self.a)

    def obj(self, i: int, thin: bool = False) -> Any:
        key = (i, thin and self.disc)
        o = self._objs.get(key)
        if o is None:
            if self.disc:  # capsule axis (local z) turned onto the segment
                dx, dy = float(self.b[i, 0] - self.a[i, 0]), float(self.b[i, 1] - self.a[i, 1])
                n = math.hypot(dx, dy)
                q = [_S2, -_S2 * dy / n, _S2 * dx / n, 0.0] if n > 0 else [1.0, 0.0, 0.0, 0.0]
                g = fcl.Capsule(_THIN if key[1] else self.r, n)
            else:
                g, q = self.geom, self.quat[i]
            tf = fcl.Transform(np.asarray(q), np.array([self.mid[i, 0], self.mid[i, 1], self.z]))
            o = fcl.CollisionObject(g, tf)
            self._objs[key] = o
        return o

    def bound(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Lower bounds [S, K] (m) on the distance between robot pieces and obstacle pieces."""
        c = self.scene.circles if idx is None else self.scene.circles[idx]
        return _seg_point_dist(self.a, self.b, c[:, :2]) - c[None, :, 2] - self.reach


def _near_pieces(robot: _Robot, pad: float) -> np.ndarray:
    """Obstacle pieces whose bounding circle comes within ``pad`` of the robot's AABB."""
    c = robot.scene.circles
    lo = np.minimum(robot.a.min(0), robot.b.min(0)) - robot.reach - pad
    hi = np.maximum(robot.a.max(0), robot.b.max(0)) + robot.reach + pad
    m = (
        (c[:, 0] + c[:, 2] >= lo[0])
        & (c[:, 0] - c[:, 2] <= hi[0])
        & (c[:, 1] + c[:, 2] >= lo[1])
        & (c[:, 1] - c[:, 2] <= hi[1])
    )
    return np.nonzero(m)[0]


def _narrow_distance(robot: _Robot, i: int, k: int) -> float:
    o = robot.scene.pieces[k]
    if robot.disc:
        return fcl.distance(robot.obj(i, thin=True), o, _DIST_REQ, fcl.DistanceResult()) - (
            robot.r - _THIN
        )
    return fcl.distance(robot.obj(i), o, _DIST_REQ, fcl.DistanceResult())


def _penetration(robot: _Robot, pairs: list[tuple[int, int]]) -> float:
    worst = 0.0
    for i, k in pairs:
        d = fcl.distance(robot.obj(i), robot.scene.pieces[k], _SIGNED_REQ, fcl.DistanceResult())
        worst = min(worst, d)
    return worst


def _min_distance(
    robot: _Robot, idx: np.ndarray, lb: np.ndarray | None = None
) -> tuple[float, int]:
    """Exact minimum distance (m) from the robot to pieces ``idx``, by increasing lower bound."""
    lb = robot.bound(idx) if lb is None else lb
    flat = lb.ravel()
    nk = lb.shape[1]
    f0 = int(np.argmin(flat))
    best = _narrow_distance(robot, f0 // nk, int(idx[f0 % nk]))
    calls = 1
    cand = np.nonzero(flat < best)[0]
    for f in cand[np.argsort(flat[cand], kind="stable")].tolist():
        if flat[f] >= best:
            break
        if f == f0:
            continue
        calls += 1
        best = min(best, _narrow_distance(robot, f // nk, int(idx[f % nk])))
    return best, calls


def _check_numpy(robot: _Robot, clearance: bool, pad: float = 0.5) -> PathCheck:
    scene = robot.scene
    n_narrow = 0
    near = _near_pieces(robot, pad if clearance else 0.0)
    lb = robot.bound(near) if len(near) else None
    if lb is not None:
        si, kj = np.nonzero(lb <= 0.0)
    else:
        si = kj = np.zeros(0, dtype=np.int64)
    # candidates in path order; stop at the first colliding robot piece
    first_piece = -1
    hits: list[tuple[int, int]] = []
    for i, k in zip(si.tolist(), near[kj].tolist(), strict=True):
        if first_piece >= 0 and i > first_piece:
            break
        n_narrow += 1
        if fcl.collide(robot.obj(i), scene.pieces[k], _COLLIDE_REQ, fcl.CollisionResult()):
            first_piece = i
            hits.append((i, k))
    collision = first_piece >= 0
    first_index = int(robot.seg[first_piece]) if collision else -1
    if not clearance:
        mc = math.nan
    elif collision:
        mc = _penetration(robot, hits)
    elif len(scene) == 0:
        mc = math.inf
    else:
        mc, calls = _min_distance(robot, near, lb) if len(near) else (math.inf, 0)
        n_narrow += calls
        if mc > pad:  # a piece outside the padded box may be nearer
            mc, calls = _min_distance(robot, np.arange(len(scene)))
            n_narrow += calls
    return PathCheck(collision, first_index, float(mc), len(robot), n_narrow, robot.margin)


def _key(o: Any) -> tuple:
    return tuple(np.round(np.r_[o.getTranslation(), o.getQuatRotation()], 9).tolist())


def _check_manager(robot: _Robot, clearance: bool) -> PathCheck:
    scene = robot.scene
    objs = [robot.obj(i) for i in range(len(robot))]
    pos: dict[tuple, int] = {}
    for i, o in enumerate(objs):
        pos.setdefault(_key(o), i)
    man = fcl.DynamicAABBTreeCollisionManager()
    man.registerObjects(objs)
    man.setup()
    state: dict[str, Any] = {"first": -1, "n": 0, "hits": []}

    def cb(o1: Any, o2: Any, st: dict) -> bool:
        ro, oo = o1, o2
        i = pos.get(_key(o1))
        if i is None:  # fcl passes (this manager's object, other's); be safe
            ro, oo, i = o2, o1, pos.get(_key(o2))
        if i is None or (st["first"] >= 0 and i >= st["first"]):
            return False
        st["n"] += 1
        if fcl.collide(ro, oo, _COLLIDE_REQ, fcl.CollisionResult()):
            st["first"] = i
            st["hits"].append((ro, oo))
        return False

    if len(scene):
        man.collide(scene.manager, state, cb)
    first_piece = state["first"]
    collision = first_piece >= 0
    if not clearance:
        mc = math.nan
    elif collision:
        mc = min(
            0.0,
            min(fcl.distance(a, b, _SIGNED_REQ, fcl.DistanceResult()) for a, b in state["hits"]),
        )
    elif len(scene) == 0:
        mc = math.inf
    else:
        if robot.disc:
            objs_d, offset = [robot.obj(i, thin=True) for i in range(len(robot))], robot.r - _THIN
        else:
            objs_d, offset = objs, 0.0
        mand = fcl.DynamicAABBTreeCollisionManager()
        mand.registerObjects(objs_d)
        mand.setup()
        dres = {"best": math.inf}

        def dcb(o1: Any, o2: Any, st: dict) -> tuple[bool, float]:
            st["best"] = min(st["best"], fcl.distance(o1, o2, _DIST_REQ, fcl.DistanceResult()))
            return False, st["best"]

        mand.distance(scene.manager, dres, dcb)
        mc = dres["best"] - offset
    first_index = int(robot.seg[first_piece]) if collision else -1
    return PathCheck(collision, first_index, float(mc), len(robot), state["n"], robot.margin)


def check_path(
    scene: FclScene,
    path: np.ndarray,
    footprint: Footprint,
    spacing: float | None = None,
    clearance: bool = False,
    broadphase: str = "numpy",
) -> PathCheck:
    """Sweep ``footprint`` along ``path`` ([M, 2] points, or [M, 3] poses with yaw in rad).

    ``spacing`` (m): pose spacing for a box (default min(0.02, inscribed radius / 4)); a disc
    is swept exactly per segment and ignores it. ``clearance=True`` also computes the exact
    minimum clearance (about 3x slower). See :class:`PathCheck`.
    """
    p = _as_path(path)
    check(
        broadphase in ("numpy", "fcl"),
        "broadphase",
        f"must be 'numpy' or 'fcl', got {broadphase!r}",
    )
    robot = _Robot(scene, p, footprint, spacing)
    if broadphase == "fcl":
        return _check_manager(robot, clearance)
    return _check_numpy(robot, clearance)


def check_paths(
    scene: FclScene,
    paths: list[np.ndarray] | np.ndarray,
    footprint: Footprint,
    spacing: float | None = None,
    clearance: bool = False,
) -> list[PathCheck]:
    """:func:`check_path` for each path of a list (or of a [B, M, 2|3] array)."""
    return [check_path(scene, p, footprint, spacing, clearance) for p in paths]


class PathValidator:
    """Accepts a path when it lies inside the bounds, ends near start and goal and is fcl-free.

    ``start_tol`` / ``goal_tol`` (m): allowed distance of the first / last point from the
    query's start / goal. The bounds test keeps the whole footprint inside (disc: the centre
    at least ``radius`` from the edges; box: every corner of every swept box).
    """

    def __init__(
        self,
        world: World,
        footprint: Footprint,
        start_tol: float = 1e-6,
        goal_tol: float = 1e-6,
        spacing: float | None = None,
        clearance: bool = True,
        scene: FclScene | None = None,
    ):
        check(start_tol >= 0, "start_tol", f"must be >= 0 m, got {start_tol}")
        check(goal_tol >= 0, "goal_tol", f"must be >= 0 m, got {goal_tol}")
        check(spacing is None or spacing > 0, "spacing", f"must be > 0 m, got {spacing}")
        self.world = world
        self.footprint = footprint
        self.start_tol = float(start_tol)
        self.goal_tol = float(goal_tol)
        self.spacing = spacing
        self.clearance = clearance
        self.scene = scene if scene is not None else FclScene.from_world(world)

    def _inside(
        self, p: np.ndarray, footprint: Footprint | None = None, tol: float = 0.0
    ) -> np.ndarray:
        fp = self.footprint if footprint is None else footprint
        if fp.kind == "disc":
            return self.world.in_bounds(p[:, :2], margin=fp.radius - tol)
        sp = self.spacing if self.spacing is not None else min(0.02, 0.25 * fp.inscribed_radius)
        poses, seg, margin = _box_poses(p, fp, sp)
        grown = Footprint("box", length=fp.length + 2 * margin, width=fp.width + 2 * margin)
        corners = grown.sample_points(poses, spacing=max(grown.length, grown.width))
        ok_pose = (
            self.world.in_bounds(corners.reshape(-1, 2), margin=-tol)
            .reshape(corners.shape[:2])
            .all(1)
        )
        ok = np.ones(len(p), dtype=bool)
        bad = seg[~ok_pose]
        ok[np.minimum(bad, len(p) - 1)] = False
        return ok

    def validate(
        self, path: np.ndarray, start: np.ndarray, goal: np.ndarray
    ) -> tuple[bool, str, PathCheck | None]:
        """(ok, reason, PathCheck or None when rejected before the fcl check)."""
        try:
            p = _as_path(path)
        except ConfigError as e:
            return False, str(e), None
        s_err = float(np.hypot(*(p[0, :2] - np.asarray(start, dtype=np.float64)[:2])))
        if not s_err <= self.start_tol:
            return False, f"start off by {s_err:.4g} m (tolerance {self.start_tol:g} m)", None
        g_err = float(np.hypot(*(p[-1, :2] - np.asarray(goal, dtype=np.float64)[:2])))
        if not g_err <= self.goal_tol:
            return False, f"goal off by {g_err:.4g} m (tolerance {self.goal_tol:g} m)", None
        inside = self._inside(p)
        if not inside.all():
            return False, f"out of bounds at point {int(np.argmin(inside))}", None
        res = check_path(self.scene, p, self.footprint, self.spacing, clearance=self.clearance)
        if res.collision:
            return False, f"collision at segment {res.first_index}", res
        if self.clearance and res.min_clearance < 0:
            # fcl.collide and fcl.distance can disagree by ~1e-7 m at a contact: a path is kept
            # only when both say free, so that no stored clearance is negative
            return False, f"collision: fcl distance {res.min_clearance:.3g} m at contact", res
        return True, "ok", res

    def check_free(
        self,
        path: np.ndarray,
        inflate: float = 0.0,
        clearance: bool = False,
        bounds_tol: float = BOUNDS_TOL,
    ) -> tuple[bool, str, PathCheck | None]:
        """(ok, reason, PathCheck or None): the bounds test and the fcl sweep of
        :meth:`validate` for a path with no query ends to meet (e.g. a decoded action), the
        footprint grown by ``inflate`` m on every side (:func:`grown`) for both. The bounds
        test lets the footprint reach ``bounds_tol`` m past the edge margin: a path that starts
        on a validated expert path hugging the margin stays accepted after float32 storage."""
        try:
            p = _as_path(path)
        except ConfigError as e:
            return False, str(e), None
        fp = grown(self.footprint, inflate)
        inside = self._inside(p, fp, bounds_tol)
        if not inside.all():
            return False, f"out of bounds at point {int(np.argmin(inside))}", None
        res = check_path(self.scene, p, fp, self.spacing, clearance=clearance)
        if res.collision:
            return False, f"collision at segment {res.first_index}", res
        return True, "ok", res


def grown(footprint: Footprint, d: float) -> Footprint:
    """``footprint`` grown by ``d`` >= 0 m on every side (disc: radius + d; box: length and
    width + 2 d): whatever lies within ``d`` of a pose of the grown footprint's sweep."""
    check(d >= 0 and math.isfinite(d), "inflate", f"must be a finite number >= 0 m, got {d}")
    if d == 0:
        return footprint
    if footprint.kind == "disc":
        return replace(footprint, radius=footprint.radius + d)
    return replace(footprint, length=footprint.length + 2 * d, width=footprint.width + 2 * d)
