"""The methods the evaluation can run, by name: where each policy class lives and how it is made.

To compare a new planner: write a class with `choose(obs) -> frontier index` (the observation is
`pipeline.sim.observation.Observation`; if it draws random numbers, `reset(seed)` seeds it per
episode), add one line here, and name it in `evaluate.methods` of a config. A planner with
constants names its section of the config's `planners` (its fields become the constructor's
keyword arguments). This module imports nothing heavy, so the config can check method names
against it before any work.
"""

import importlib

# name -> (module:class, its section of `planners` or None). "learned" methods get the trained
# Q-network.
POLICIES = {
    "learned": ("pipeline.agents.training:GreedyPolicy", None),
    "learned_nocomm": ("pipeline.agents.training:GreedyPolicy", None),
    "learned_ensemble": ("pipeline.agents.training:EnsemblePolicy", None),
    "learned_cautious": ("pipeline.agents.training:CautiousPolicy", "learned_cautious"),
    "learned_loops": ("pipeline.agents.training:LoopsPolicy", "learned_loops"),
    "nearest": ("pipeline.agents.baselines:NearestFrontier", None),
    "random": ("pipeline.agents.baselines:RandomFrontier", None),
    "nearest_revisit": ("pipeline.agents.baselines:NearestRevisit", "nearest_revisit"),
    "nearest_periodic": ("pipeline.agents.baselines:NearestPeriodic", "nearest_periodic"),
    "cost_utility": ("pipeline.agents.baselines:CostUtility", "cost_utility"),
    "em": ("pipeline.agents.em:EMPlanner", "em"),
    "nearest_em": ("pipeline.agents.em:NearestEM", "nearest_em"),
}
# Methods that act without any communication (the evaluation forces drop = 1 for them).
NO_COMMUNICATION = ("learned_nocomm",)
# Learned methods that act on every training seed's network at once (one episode, not one per
# seed; they get the list of networks).
ENSEMBLES = ("learned_ensemble",)


def is_learned(name: str) -> bool:
    return name.startswith("learned")


def planner_params(name: str, planners) -> dict:
    """The constructor's keyword arguments of method `name` from the config's `planners`."""
    import dataclasses
    section = POLICIES[name][1]
    return dataclasses.asdict(getattr(planners, section)) if section else {}


def build(name: str, q=None, seed: int = 0, params: dict | None = None):
    """A fresh policy object for method `name` (q: the trained Q-network for learned ones, the
    list of them for an ensemble; params: its planner constants, `planner_params`)."""
    target, _ = POLICIES[name]
    kwargs = dict(params or {})
    module, cls = target.split(":")
    klass = getattr(importlib.import_module(module), cls)
    if is_learned(name):
        return klass(q, **kwargs)
    if cls == "RandomFrontier":
        return klass(seed=seed, **kwargs)
    return klass(**kwargs)
