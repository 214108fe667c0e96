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


@pytest.fixture(scope="module")
def smoke_tasks():
    """The smoke config's nearest-frontier evaluation episodes (one seed per map)."""
    from pipeline.agents.training import net_params, reward_params
    from pipeline.evaluation import grid
    from pipeline.sim.world import generate_maps
    cfg = load_config("smoke", ["evaluate.methods=[nearest]", "evaluate.sweeps=[]",
                                "evaluate.map_sets=[]", "evaluate.seeds=1"])
    return grid(cfg, {"main": generate_maps(cfg.maps)}, None, reward_params(cfg),
                net_params(cfg))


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


# The test modules that read the smoke pipeline's outputs (the session fixture `smoke_outputs`,
# ~80 s to build). Under pytest-xdist (`make test` runs `-n 2`) they go to one worker, so the
# fixture is built once; every other test is sent on its own. (xdist's own `--dist loadgroup`
# cannot do it under pytest 9: it renames the collected items, which pytest 9 no longer allows.)
SMOKE_OUTPUT_MODULES = ("tests/test_analysis.py", "tests/test_choices.py", "tests/test_imitation.py",
                        "tests/test_reliability.py", "tests/test_shipped.py")


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    if config.getvalue("dist") != "load":
        return None
    from xdist.scheduler import LoadScopeScheduling

    class SmokeOutputsTogether(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return "smoke_outputs" if nodeid.split("::")[0] in SMOKE_OUTPUT_MODULES else nodeid

    return SmokeOutputsTogether(config, log)


def pytest_collection_modifyitems(items):
    unlisted = sorted({it.nodeid.split("::")[0] for it in items
                       if "smoke_outputs" in getattr(it, "fixturenames", ())}
                      - set(SMOKE_OUTPUT_MODULES))
    if unlisted:
        raise pytest.UsageError(f"{', '.join(unlisted)} use smoke_outputs: add them to "
                                "SMOKE_OUTPUT_MODULES in tests/conftest.py")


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
