"""The mission area: landmarks (point features that are also round obstacles), walls, robot starts.

`generate_map(params, index)` draws map `index` from `SeedSequence([base_seed, index])` alone, so a
map does not change when the number of maps does. Coordinates are rounded to the millimetre when
drawn (and the constraints checked on the rounded values) so the serialised maps are byte-identical
on every machine. `MapSpec.to_dict` / `from_dict` give the plain JSON form the maps stage writes.
"""

import time
from dataclasses import dataclass

import numpy as np

from pipeline.config import MapsConfig

DECIMALS = 3  # millimetres
FORMAT = "pipeline.maps/1"
# Bounds of the placement searches, whatever the config: wall-clock seconds per map, and random
# candidates per map in all (first robots and teammates together) as a multiple of max_tries.
SEARCH_SECONDS = 30.0
TEAM_DRAWS_PER_TRY = 10


class MapGenerationError(RuntimeError):
    """A map the config describes could not be placed; the message names the keys to change."""


@dataclass(frozen=True)
class MapSpec:
    """One environment: a `size` x `size` square with walls on its four sides."""
    index: int
    seed: tuple[int, int]          # (base_seed, index): the SeedSequence entropy of this map
    size: float                    # side, m; the area is [0, size] x [0, size]
    boundary_band: float           # band along the walls with no landmarks, starts or frontiers, m
    landmark_radius: float         # obstacle radius of every landmark, m
    landmarks: np.ndarray          # (L, 2) landmark centres, m
    starts: np.ndarray             # (R, 3) robot start poses (x, y, heading in rad)

    def to_dict(self) -> dict:
        return {
            "index": self.index,
            "seed": list(self.seed),
            "size": self.size,
            "boundary_band": self.boundary_band,
            "landmark_radius": self.landmark_radius,
            "landmarks": [[float(x), float(y)] for x, y in self.landmarks],
            "starts": [[float(x), float(y), float(t)] for x, y, t in self.starts],
        }

    @staticmethod
    def from_dict(d: dict) -> "MapSpec":
        return MapSpec(
            index=int(d["index"]),
            seed=(int(d["seed"][0]), int(d["seed"][1])),
            size=float(d["size"]),
            boundary_band=float(d["boundary_band"]),
            landmark_radius=float(d["landmark_radius"]),
            landmarks=np.asarray(d["landmarks"], dtype=float).reshape(-1, 2),
            starts=np.asarray(d["starts"], dtype=float).reshape(-1, 3),
        )

    def inside(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether points (..., 2) lie inside the area shrunk by `margin` on every side."""
        xy = np.asarray(xy, dtype=float)
        return np.all((xy >= margin) & (xy <= self.size - margin), axis=-1)

    def obstacle_clearance(self, xy: np.ndarray) -> np.ndarray:
        """Distance from points (..., 2) to the nearest landmark surface (inf without landmarks)."""
        xy = np.asarray(xy, dtype=float)
        if len(self.landmarks) == 0:
            return np.full(xy.shape[:-1], np.inf)
        d = np.linalg.norm(xy[..., None, :] - self.landmarks, axis=-1)
        return d.min(axis=-1) - self.landmark_radius


def _round(a: np.ndarray) -> np.ndarray:
    return np.round(a, DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0


def _place_landmarks(p: MapsConfig, rng: np.random.Generator, deadline: float) -> np.ndarray:
    lo, hi = p.boundary_band, p.size - p.boundary_band
    pts = np.empty((0, 2))
    tries = 0
    while len(pts) < p.landmarks:
        tries += 1
        if tries > p.max_tries or time.monotonic() > deadline:
            raise MapGenerationError(
                f"maps.landmarks = {p.landmarks}: placed only {len(pts)} at maps.min_spacing = "
                f"{p.min_spacing} m in {tries - 1} tries; lower maps.landmarks or "
                f"maps.min_spacing, or raise maps.max_tries")
        c = _round(rng.uniform(lo, hi, size=2))
        if len(pts) == 0 or np.min(np.linalg.norm(pts - c, axis=1)) >= p.min_spacing:
            pts = np.vstack([pts, c])
    return pts


def _place_team(p: MapsConfig, landmarks: np.ndarray, rng: np.random.Generator,
                deadline: float) -> np.ndarray:
    lo, hi = p.boundary_band, p.size - p.boundary_band
    keep_out = p.landmark_radius + p.start_clearance

    def clear(c: np.ndarray) -> bool:
        if not (lo <= c[0] <= hi and lo <= c[1] <= hi):
            return False
        return len(landmarks) == 0 or np.min(np.linalg.norm(landmarks - c, axis=1)) >= keep_out

    draws = 0
    for _ in range(p.max_tries):
        draws += 1
        if draws > TEAM_DRAWS_PER_TRY * p.max_tries or time.monotonic() > deadline:
            break
        first = _round(rng.uniform(lo, hi, size=2))
        if not clear(first):
            continue
        team = [first]
        for _ in range(p.max_tries):
            if len(team) == p.robots:
                break
            draws += 1
            if draws > TEAM_DRAWS_PER_TRY * p.max_tries or time.monotonic() > deadline:
                break
            # uniform in the disc of radius start_max_distance around the first robot
            r = p.start_max_distance * np.sqrt(rng.uniform())
            a = rng.uniform(-np.pi, np.pi)
            c = _round(first + r * np.array([np.cos(a), np.sin(a)]))
            d = np.linalg.norm(np.asarray(team) - c, axis=1)
            if clear(c) and d.min() >= p.start_min_distance and d.max() <= p.start_max_distance:
                team.append(c)
        if len(team) == p.robots:
            headings = _round(rng.uniform(-np.pi, np.pi, size=p.robots))
            return np.column_stack([np.asarray(team), headings])
    raise MapGenerationError(
        f"maps.robots = {p.robots}: could not place them pairwise {p.start_min_distance}-"
        f"{p.start_max_distance} m apart and {keep_out} m clear of landmarks in {draws} draws; "
        f"lower maps.robots, maps.start_min_distance or maps.start_clearance, or raise "
        f"maps.start_max_distance")


def generate_map(p: MapsConfig, index: int) -> MapSpec:
    """Map `index` of the set described by `p`, derived from (p.base_seed, index) alone."""
    rng = np.random.default_rng(np.random.SeedSequence([p.base_seed, index]))
    deadline = time.monotonic() + SEARCH_SECONDS
    landmarks = _place_landmarks(p, rng, deadline)
    starts = _place_team(p, landmarks, rng, deadline)
    return MapSpec(index=index, seed=(p.base_seed, index), size=float(p.size),
                   boundary_band=float(p.boundary_band), landmark_radius=float(p.landmark_radius),
                   landmarks=landmarks, starts=starts)


def generate_maps(p: MapsConfig) -> list[MapSpec]:
    return [generate_map(p, k) for k in range(p.count)]


def maps_document(maps: list[MapSpec]) -> dict:
    """The JSON document of a map set (see README, 'Maps format')."""
    return {"format": FORMAT, "maps": [m.to_dict() for m in maps]}


def maps_from_document(doc: dict) -> list[MapSpec]:
    if doc.get("format") != FORMAT:
        raise ValueError(f"not a maps document of format {FORMAT}: {doc.get('format')!r}")
    return [MapSpec.from_dict(d) for d in doc["maps"]]
