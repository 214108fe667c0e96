"""The methods the evaluation can run, by name: where each policy class lives and how it is made.

To compare a new planner: write a class with `choose(obs, env) -> frontier index` (and, if it
draws random numbers, `reset(env)` to seed itself per episode), add one line here, and name it in
`evaluate.methods` of a config. This module imports nothing heavy, so the config can check method
names against it before any work.
"""

import importlib

# name -> (module:class, keyword arguments). "learned" methods get the trained Q-network.
POLICIES = {
    "learned": ("pipeline.agents.training:GreedyPolicy", {}),
    "learned_nocomm": ("pipeline.agents.training:GreedyPolicy", {}),
    "nearest": ("pipeline.agents.baselines:NearestFrontier", {}),
    "random": ("pipeline.agents.baselines:RandomFrontier", {}),
    "cost_utility": ("pipeline.agents.baselines:CostUtility", {}),
    "em": ("pipeline.agents.em:EMPlanner", {}),
}
# Methods that act without any communication (the evaluation forces drop = 1 for them).
NO_COMMUNICATION = ("learned_nocomm",)


def is_learned(name: str) -> bool:
    return name.startswith("learned")


def build(name: str, q=None, seed: int = 0):
    """A fresh policy object for method `name` (q: the trained Q-network for learned ones)."""
    target, kwargs = POLICIES[name]
    module, cls = target.split(":")
    klass = getattr(importlib.import_module(module), cls)
    if is_learned(name):
        return klass(q, **kwargs)
    if cls == "RandomFrontier":
        return klass(seed=seed, **kwargs)
    return klass(**kwargs)
