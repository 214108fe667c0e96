"""The layering: imports point one way, the simulator never loads torch, policies read only
their observation, the README's planner example runs."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "pipeline"

# lowest first; a module may import its own layer and the layers below it
LAYERS = [
    ("pipeline.geometry", "pipeline.noise", "pipeline.methods", "pipeline.parallel",
     "pipeline.analysis"),
    ("pipeline.config",),
    ("pipeline.mapping",),
    ("pipeline.sim",),
    ("pipeline.agents",),
    ("pipeline.evaluation", "pipeline.belief", "pipeline.headroom", "pipeline.lookahead_choices",
     "pipeline.lookahead_imitation"),
    ("pipeline.cache",),
    ("pipeline.stages",),
    ("pipeline.__main__",),
]


def _layer(module: str) -> int | None:
    for i, names in enumerate(LAYERS):
        if any(module == n or module.startswith(n + ".") for n in names):
            return i
    return None


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        name = ".".join(rel.parts)
        yield name.removesuffix(".__init__"), ast.parse(path.read_text())


def _imports(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                is_module = (ROOT / Path(*full.split("."))).with_suffix(".py").exists() or \
                    (ROOT / Path(*full.split("."))).is_dir()
                yield full if is_module else node.module


def test_every_module_has_a_layer():
    missing = [m for m, _ in _modules() if m != "pipeline" and _layer(m) is None]
    assert not missing, f"modules without a layer in LAYERS: {missing}"


def test_no_module_imports_a_higher_layer():
    bad = []
    for name, tree in _modules():
        own = _layer(name)
        for imp in _imports(tree):
            if imp.startswith("pipeline.") and own is not None:
                theirs = _layer(imp)
                if theirs is not None and theirs > own:
                    bad.append(f"{name} (layer {own}) imports {imp} (layer {theirs})")
    assert not bad, "\n".join(bad)


def test_no_module_imports_a_private_name_of_another():
    bad = []
    for name, tree in _modules():
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("pipeline"):
                bad += [f"{name}: {node.module}.{a.name}" for a in node.names
                        if a.name.startswith("_")]
    assert not bad, bad


def test_the_simulator_and_the_planners_do_not_load_torch():
    code = ("import sys, pipeline.sim.episode, pipeline.sim.rollout, pipeline.agents.baselines, "
            "pipeline.agents.em, pipeline.methods, pipeline.config; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('torch', 'torch_geometric')))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == "[]", out


def _policy_classes():
    for path in sorted((PACKAGE / "agents").glob("*.py")):
        tree = ast.parse(path.read_text())
        for cls in ast.walk(tree):
            if isinstance(cls, ast.ClassDef) and any(
                    isinstance(f, ast.FunctionDef) and f.name == "choose" for f in cls.body):
                yield path.name, cls


def test_policies_read_only_their_observation():
    """Every `choose` takes (self, obs) and `reset` (self, seed); no policy class mentions an
    environment."""
    found = 0
    for fname, cls in _policy_classes():
        found += 1
        for f in cls.body:
            if isinstance(f, ast.FunctionDef) and f.name in ("choose", "reset"):
                args = [a.arg for a in f.args.args]
                assert args == ["self", "obs" if f.name == "choose" else "seed"], \
                    (fname, cls.name, f.name, args)
        names = {n.id for n in ast.walk(cls) if isinstance(n, ast.Name)} | \
            {a.arg for n in ast.walk(cls) if isinstance(n, ast.arguments) for a in n.args}
        assert "env" not in names, f"{fname}:{cls.name} mentions env"
    assert found >= 6   # random, nearest, cost-utility, EM, greedy, epsilon-greedy


def test_the_readme_planner_example_runs(paper_world, paper_cfg):
    """The README's "add a planner" block, executed as written, on a real episode."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## Add a planner.*?```python\n(.*?)```", text, re.S)
    assert block, "README has no python block under '## Add a planner'"
    code = block.group(1)
    assert len(code.strip().splitlines()) <= 15
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    from pipeline.agents.training import reward_params
    from pipeline.sim.episode import TeamEnv
    from pipeline.sim.rollout import run_episode
    from tests.conftest import sim_with
    planner = next(v for v in scope.values() if isinstance(v, type) and hasattr(v, "choose"))()
    env = TeamEnv(paper_world, sim_with(paper_cfg.sim, max_steps=60))
    s = run_episode(env, planner, seed=0, rp=reward_params(paper_cfg))
    assert s.decisions >= 3 and s.eta > 0 and np.isfinite(s.rmse_pose)
