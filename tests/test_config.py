"""Config validation: every kind of bad input gives one line naming the key, exit 2, no work."""

import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["paper", "smoke"])
def test_shipped_configs_load(name):
    cfg = load_config(name)
    assert cfg.name == name


def test_paper_config_is_the_papers_setting():
    m = load_config("paper").maps
    assert (m.count, m.size, m.landmarks) == (20, 80.0, 20)
    assert m.start_max_distance <= 7.5


def test_override_applies():
    assert load_config("smoke", ["maps.count=7"]).maps.count == 7


@pytest.mark.parametrize("override, needle", [
    ("maps.count=-1", "maps.count = -1: allowed values are >= 1"),
    ("maps.count=abc", "maps.count:"),
    ("maps.cont=3", "maps.cont: unknown key; allowed keys in 'maps': count"),
    ("nosuch.key=3", "nosuch: unknown key"),
    ("maps.landmark_radius=0", "maps.landmark_radius = 0.0: allowed values are >= 0.01"),
    ("maps.landmarks=5000", "maps.landmarks = 5000: cannot be placed"),
    ("maps.boundary_band=45", "maps.boundary_band = 45.0: must be < maps.size / 2"),
    ("maps.min_spacing=0.9", "maps.min_spacing = 0.9: must exceed twice"),
    ("maps.size=inf", "maps.size = inf"),
    ("maps.count", "overrides are written key=value"),
    ("train.net.features=lm",
     "train.net.features = 'lm': allowed values are one of paper, landmarks, clock"),
])
def test_bad_values_name_the_key(override, needle):
    with pytest.raises(ConfigError) as err:
        load_config("paper", [override])
    msg = str(err.value)
    assert needle in msg
    assert "\n" not in msg


def test_unknown_config_name():
    with pytest.raises(ConfigError, match="available: .*paper"):
        load_config("no-such-config")


def test_cli_bad_config_is_one_line_exit_2_nothing_written(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "pipeline", "maps", "--config", "paper", "maps.count=-1"],
        cwd=tmp_path, capture_output=True, text=True,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == ["config error: maps.count = -1: allowed values are >= 1 and <= 10000"]
    assert "Traceback" not in proc.stderr
    assert list(tmp_path.iterdir()) == []
