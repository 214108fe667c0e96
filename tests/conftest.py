import dataclasses
import warnings

import pytest

from pipeline.config import load_config
from pipeline.sim.world import generate_map


@pytest.fixture(scope="session")
def paper_cfg():
    return load_config("paper")


@pytest.fixture(scope="session")
def paper_world(paper_cfg):
    return generate_map(paper_cfg.maps, 0)


def noise_with(**kw):
    """The paper config's noise model with fields of `pipeline.noise.NoiseModel` replaced."""
    from pipeline.sim.episode import noise_model
    return dataclasses.replace(noise_model(load_config("paper").sim), **kw)


def sim_with(sim, **episode):
    """A SimConfig with episode fields replaced (e.g. sigma_max=1e9 to run to the step limit)."""
    return dataclasses.replace(sim, episode=dataclasses.replace(sim.episode, **episode))


# Training small enough for tests of its machinery (determinism, resume, workers, kills): the
# smoke config on maps of the smoke evaluation's tiny set, 100 decisions in rounds of 4 episodes,
# updates from the 32nd transition (about 80 of them, 5 rounds).
QUICK_TRAINING = ("maps.size=24.0", "maps.landmarks=2", "train.decisions=100",
                  "train.episodes_per_round=4", "train.dqn.learning_starts=32")


def quick_training(*overrides: str):
    """The smoke config with QUICK_TRAINING and `overrides` (later ones win)."""
    return load_config("smoke", [*QUICK_TRAINING, *overrides])


@pytest.fixture(scope="session")
def smoke_outputs(tmp_path_factory):
    """The smoke pipeline end to end (the end-to-end test), in a fresh root; tests that change
    files copy it first."""
    from pipeline.cache import Pipeline
    from pipeline.stages import STAGES
    root = tmp_path_factory.mktemp("smoke")
    cfg = load_config("smoke")
    pipe = Pipeline(STAGES, root=root)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        pipe.ensure("figures", cfg, log=lambda s: None)
    return root, cfg
