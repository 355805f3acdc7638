"""Start/goal queries: uniform in free space, clear of obstacles, reachable (same component).

A query end is a point (m, world frame) where the footprint's circumscribed disc fits with
``min_clearance`` to spare (``world.signed_distance(p) - R >= min_clearance``) and lies inside
the bounds shrunk by R. Points are drawn uniformly in the shrunk bounds and rejected, so they
are exactly uniform over that free set. Start and goal share a free component of
``footprint.free_components(world)`` and are ``min_distance`` to ``max_distance`` m apart.
Every draw comes from the ``rng`` passed in: the same rng state gives the same queries.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopath_data.config import check, check_range, check_settings, setting
from autopath_data.errors import WorldError
from autopath_data.worlds.footprint import Footprint
from autopath_data.worlds.world import World


@dataclass(frozen=True)
class QueryConfig:
    """Query constraints: ``min_clearance`` (m) at both ends, start-goal distance in
    [``min_distance``, ``max_distance``] m, at most ``max_tries`` vectorised draw rounds.
    ``component_margin`` (m): both ends must lie in one component of the free space with this
    much clearance beyond the footprint (set it to the expert solver's safety margin, so
    that no query needs a passage the expert may not use)."""

    min_clearance: float = setting(0.05, ge=0, le=10, unit="m")
    min_distance: float = setting(1.0, ge=0, le=10**4, unit="m")
    max_distance: float = math.inf  # no upper limit; else in (0, 10_000] m
    max_tries: int = setting(50, ge=1, le=10**4)
    component_margin: float = setting(0.0, ge=0, le=10, unit="m")

    def __post_init__(self) -> None:
        check_settings(self)
        check(
            self.max_distance > self.min_distance,
            "max_distance",
            f"must be > min_distance ({self.min_distance} m), got {self.max_distance}",
        )
        if not math.isinf(self.max_distance):
            check_range(self.max_distance, "max_distance", 0, 10**4, lo_open=True, unit="m")


def _name(world: World) -> str:
    return f"world family={world.family!r} seed={world.seed} hash={world.content_hash}"


class QuerySampler:
    """Start/goal queries of one world for one footprint: uniform free points (rejection in the
    bounds shrunk by the circumscribed radius R) that share a free component.

    ``labels``: precomputed ``footprint.free_components(world, margin=component_margin)``
    (saves its cost); the sampler computes them otherwise. Build it once per world and draw
    from it as often as needed (:meth:`pairs`, :meth:`goal_major`). Raises WorldError when
    the world has no free space for the footprint.
    """

    def __init__(
        self,
        world: World,
        footprint: Footprint,
        config: QueryConfig | None = None,
        labels: np.ndarray | None = None,
    ):
        config = config or QueryConfig()
        self.world, self.footprint, self.config = world, footprint, config
        self.r = footprint.circumscribed_radius
        x0, y0, x1, y1 = world.bounds
        self.lo = np.array([x0 + self.r, y0 + self.r])
        self.hi = np.array([x1 - self.r, y1 - self.r])
        if labels is None:
            labels = footprint.free_components(world, margin=config.component_margin)
        self.labels = np.asarray(labels)
        if self.labels.shape != world.shape:
            raise WorldError(
                f"labels must have the world's grid shape {world.shape}, got {self.labels.shape}"
            )
        # estimate the acceptance rate from the grid (to size each round's batch)
        free = footprint.free_grid(world, margin=config.min_clearance) & (self.labels > 0)
        gx = (world.xs >= self.lo[0]) & (world.xs <= self.hi[0])
        gy = (world.ys >= self.lo[1]) & (world.ys <= self.hi[1])
        inner = free[np.ix_(gy, gx)]
        if not np.all(self.hi > self.lo) or not inner.any():
            raise WorldError(
                f"{_name(world)} has no free space for a {footprint.kind} footprint "
                f"(circumscribed radius {self.r:g} m) with clearance {config.min_clearance:g} m"
            )
        self.rate = float(inner.mean())

    def _draw(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Up to ``n`` free points [k, 2] and their component labels [k] (one round)."""
        p = self.lo + (self.hi - self.lo) * rng.random((n, 2))
        ok = self.world.signed_distance(p) - self.r >= self.config.min_clearance
        p = p[ok]
        lab = self.footprint.component_of(self.world, p, self.labels)
        keep = lab > 0
        return p[keep], lab[keep]

    def _batch(self, want: int) -> int:
        return int(min(max(64, math.ceil(1.3 * want / max(self.rate, 1e-4))), 2_000_000))

    def _dist_ok(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1])
        return (d >= self.config.min_distance) & (d <= self.config.max_distance)

    def pairs(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` (start, goal) pairs: ``starts[n, 2]``, ``goals[n, 2]`` (m, world frame).

        WorldError when ``n`` pairs are not found within ``config.max_tries`` rounds.
        """
        config, world = self.config, self.world
        check(
            isinstance(n, (int, np.integer)) and n >= 0, "n", f"must be an integer >= 0, got {n!r}"
        )
        starts, goals = [], []
        have = 0
        pair_rate = 1.0
        for _ in range(config.max_tries):
            if have >= n:
                break
            m = self._batch(math.ceil((n - have) / pair_rate))
            s, ls = self._draw(m, rng)
            g, lg = self._draw(m, rng)
            k = min(len(s), len(g))
            s, g = s[:k], g[:k]
            ok = (ls[:k] == lg[:k]) & self._dist_ok(s, g)
            pair_rate = max(float(ok.mean()) if k else 0.0, 1e-3)
            starts.append(s[ok])
            goals.append(g[ok])
            have += int(ok.sum())
        if have < n:
            raise WorldError(
                f"{_name(world)}: found only {have} of {n} start/goal pairs in {config.max_tries} "
                f"rounds (min_clearance {config.min_clearance} m, "
                f"distance {config.min_distance}..{config.max_distance} m)"
            )
        if n == 0:
            return np.zeros((0, 2)), np.zeros((0, 2))
        return np.concatenate(starts)[:n], np.concatenate(goals)[:n]

    def goal_major(
        self, n_goals: int, starts_per_goal: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Goal-major queries: ``n_goals`` goals, each with ``starts_per_goal`` starts.

        Returns ``starts[G*S, 2]``, ``goals[G*S, 2]`` with ``goals[g*S + j]`` = goal g (each
        goal repeated S times, so a per-goal solver such as FMM solves once per block). Every
        pair obeys the same constraints as :meth:`pairs`; goals are uniform among those that
        have a valid start (each goal comes from a valid pair).
        """
        config, world = self.config, self.world
        check(
            isinstance(starts_per_goal, (int, np.integer)) and starts_per_goal >= 1,
            "starts_per_goal",
            f"must be an integer >= 1, got {starts_per_goal!r}",
        )
        first_s, goals = self.pairs(n_goals, rng)
        spg = int(starts_per_goal)
        out = np.zeros((len(goals), spg, 2))
        out[:, 0] = first_s
        filled = np.ones(len(goals), dtype=np.int64)
        goal_lab = self.footprint.component_of(world, goals, self.labels)
        rate = 1.0
        for _ in range(config.max_tries):
            todo = np.nonzero(filled < spg)[0]
            if len(todo) == 0:
                break
            per = max(8, math.ceil(1.3 * (spg - filled[todo]).max() / rate))
            m = self._batch(per * len(todo))
            p, lab = self._draw(m, rng)
            per = len(p) // len(todo)
            if per == 0:
                continue
            cand = p[: per * len(todo)].reshape(len(todo), per, 2)
            cl = lab[: per * len(todo)].reshape(len(todo), per)
            ok = (cl == goal_lab[todo, None]) & self._dist_ok(cand, goals[todo, None, :])
            rate = max(float(ok.mean()), 1e-3)
            rank = np.cumsum(ok, axis=1) - 1 + filled[todo, None]  # slot each accepted start
            take = ok & (rank < spg)
            rows, cols = np.nonzero(take)
            out[todo[rows], rank[rows, cols]] = cand[rows, cols]
            filled[todo] += take.sum(1)
        if np.any(filled < spg):
            raise WorldError(
                f"{_name(world)}: found only {int(filled.sum())} of {len(goals) * spg} starts "
                f"for {len(goals)} goals in {config.max_tries} rounds "
                f"(distance {config.min_distance}..{config.max_distance} m)"
            )
        return out.reshape(-1, 2), np.repeat(goals, spg, axis=0)


def sample_queries(
    world: World,
    footprint: Footprint,
    n: int,
    rng: np.random.Generator,
    config: QueryConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` (start, goal) pairs of one world (:meth:`QuerySampler.pairs`; for repeated draws
    or precomputed free-component labels, build the :class:`QuerySampler` once)."""
    return QuerySampler(world, footprint, config).pairs(n, rng)


def sample_goals_and_starts(
    world: World,
    footprint: Footprint,
    n_goals: int,
    starts_per_goal: int,
    rng: np.random.Generator,
    config: QueryConfig | None = None,
    labels: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Goal-major queries (:meth:`QuerySampler.goal_major`): ``n_goals`` goals, each with
    ``starts_per_goal`` starts; ``labels`` as :class:`QuerySampler`'s."""
    return QuerySampler(world, footprint, config, labels).goal_major(n_goals, starts_per_goal, rng)
