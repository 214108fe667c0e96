"""The maps stage: count, size, landmarks, spacing, starts, determinism."""

import hashlib
import json
from itertools import combinations

import numpy as np
import pytest

from pipeline.cache import Pipeline
from pipeline.config import load_config
from pipeline.sim.world import generate_map, generate_maps
from pipeline.stages import STAGES
from pipeline.stages.maps import MAPS_FILE, load


@pytest.fixture(scope="module")
def paper():
    return load_config("paper")


@pytest.fixture(scope="module")
def paper_maps(paper):
    return generate_maps(paper.maps)


def test_count_size_landmarks(paper, paper_maps):
    assert len(paper_maps) == 20
    for m in paper_maps:
        assert m.size == 80.0
        assert m.landmarks.shape == (20, 2)
        assert m.starts.shape == (paper.maps.robots, 3)


def test_landmarks_spaced_and_out_of_the_band(paper, paper_maps):
    p = paper.maps
    for m in paper_maps:
        assert m.inside(m.landmarks, margin=p.boundary_band).all()
        d = np.linalg.norm(m.landmarks[:, None] - m.landmarks[None], axis=-1)
        d[np.diag_indices_from(d)] = np.inf
        assert d.min() >= p.min_spacing


def test_robots_within_range_and_clear(paper, paper_maps):
    p = paper.maps
    for m in paper_maps:
        xy = m.starts[:, :2]
        assert m.inside(xy, margin=p.boundary_band).all()
        assert (m.obstacle_clearance(xy) >= p.start_clearance).all()
        for a, b in combinations(range(len(xy)), 2):
            d = np.linalg.norm(xy[a] - xy[b])
            assert p.start_min_distance <= d <= p.start_max_distance <= 7.5
        assert (np.abs(m.starts[:, 2]) <= np.pi).all()


def test_map_k_independent_of_count(paper):
    small = load_config("paper", ["maps.count=3"]).maps
    for k in range(3):
        assert generate_map(small, k).to_dict() == generate_map(paper.maps, k).to_dict()


def test_maps_differ(paper_maps):
    assert not np.allclose(paper_maps[0].landmarks, paper_maps[1].landmarks)


def test_stage_byte_identical_and_cached(tmp_path):
    cfg = load_config("smoke")
    digests = []
    for run in ("a", "b"):
        pipe = Pipeline(STAGES, root=tmp_path / run)
        logs = []
        folder = pipe.ensure("maps", cfg, log=logs.append)
        digests.append(hashlib.sha256((folder / MAPS_FILE).read_bytes()).hexdigest())
        assert (folder / "preview.png").stat().st_size > 0
        pipe.ensure("maps", cfg, log=logs.append)
        assert "cached" in logs[-1]
    assert digests[0] == digests[1]
    maps = load(folder)
    assert len(maps) == cfg.maps.count
    doc = json.loads((folder / MAPS_FILE).read_text())
    assert doc["format"] == "pipeline.maps/1"
    assert [m.to_dict() for m in maps] == doc["maps"]
