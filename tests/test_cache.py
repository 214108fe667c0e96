"""Stage keys, downstream invalidation, code fingerprints, atomic folders."""

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from pipeline.cache import Pipeline, Stage, code_fingerprint
from pipeline.config import load_config
from pipeline.stages import STAGES

ROOT = Path(__file__).resolve().parents[1]


def _write(name):
    def run(cfg, inputs, out):
        for i, folder in inputs.items():
            assert (folder / "manifest.json").is_file(), "inputs are finished before use"
        (out / f"{name}.txt").write_text(name)
    return run


@pytest.fixture
def code_root(tmp_path):
    root = tmp_path / "code"
    root.mkdir()
    for f in ("up.py", "down.py"):
        (root / f).write_text(f"# {f}\n")
    return root


def _pipe(root, code_root):
    stages = {
        "up": Stage("up", "data", ("maps",), (), ("up.py",), _write("up")),
        "down": Stage("down", "results", ("bench",), ("up",), ("down.py",), _write("down")),
    }
    return Pipeline(stages, root=root, code_root=code_root)


def test_own_config_change_moves_stage_and_downstream(tmp_path, code_root):
    p = _pipe(tmp_path, code_root)
    a, b = load_config("smoke"), load_config("smoke", ["maps.count=4"])
    assert p.key("up", a) != p.key("up", b)
    assert p.key("down", a) != p.key("down", b)


def test_downstream_config_change_keeps_upstream_key(tmp_path, code_root):
    p = _pipe(tmp_path, code_root)
    a, b = load_config("smoke"), load_config("smoke", ["bench.repeats=9"])
    assert p.key("up", a) == p.key("up", b)
    assert p.key("down", a) != p.key("down", b)


def test_code_change_moves_key(tmp_path, code_root):
    p = _pipe(tmp_path, code_root)
    cfg = load_config("smoke")
    up, down = p.key("up", cfg), p.key("down", cfg)
    (code_root / "down.py").write_text("# changed\n")
    assert p.key("up", cfg) == up and p.key("down", cfg) != down
    (code_root / "up.py").write_text("# changed\n")
    assert p.key("up", cfg) != up


def test_ensure_returns_the_folder_it_wrote_when_the_source_changes_meanwhile(tmp_path,
                                                                              code_root):
    """A source file edited while its stage runs: the run finishes under the key it began with,
    and `ensure` returns that folder (not the new key's, which does not exist)."""
    def run(cfg, inputs, out):
        (code_root / "down.py").write_text("# edited while running\n")
        (out / "down.txt").write_text("down")

    p = _pipe(tmp_path, code_root)
    p.stages["down"] = Stage("down", "results", ("bench",), ("up",), ("down.py",), run)
    cfg = load_config("smoke")
    began = p.key("down", cfg)
    folder = p.ensure("down", cfg, log=lambda s: None)
    assert folder.name == began != p.key("down", cfg)
    assert (folder / "down.txt").read_text() == "down"


def test_real_maps_stage_key_follows_its_source(tmp_path):
    import shutil
    code = tmp_path / "pipeline"
    shutil.copytree(ROOT / "pipeline", code, ignore=shutil.ignore_patterns("__pycache__"))
    cfg = load_config("smoke")
    before = Pipeline(STAGES, tmp_path, code_root=code).key("maps", cfg)
    with open(code / "sim" / "world.py", "a") as f:
        f.write("\n# a change\n")
    assert Pipeline(STAGES, tmp_path, code_root=code).key("maps", cfg) != before


def test_fingerprint_is_content_based(code_root):
    a = code_fingerprint(("up.py",), code_root)
    os.utime(code_root / "up.py", (0, 0))
    assert code_fingerprint(("up.py",), code_root) == a


def test_cached_stage_is_not_rerun(tmp_path, code_root):
    p = _pipe(tmp_path, code_root)
    cfg = load_config("smoke")
    logs = []
    p.ensure("down", cfg, log=logs.append)
    p.ensure("down", cfg, log=logs.append)
    assert [line.split(":")[1].split(",")[0].strip().split()[0] for line in logs] == \
        ["done", "done", "cached", "cached"]
    manifest = (p.folder("down", cfg) / "manifest.json").read_text()
    for field in ('"stage"', '"key"', '"config"', '"inputs"', '"code"', '"libraries"',
                  '"started"', '"seconds"'):
        assert field in manifest


def test_failed_stage_leaves_nothing_finished(tmp_path, code_root):
    p = _pipe(tmp_path, code_root)
    cfg = load_config("smoke")

    def boom(cfg, inputs, out):
        (out / "half.txt").write_text("half")
        raise RuntimeError("killed mid-write")

    p.stages["up"] = Stage("up", "data", ("maps",), (), ("up.py",), boom)
    with pytest.raises(RuntimeError):
        p.ensure("up", cfg)
    parent = tmp_path / "data" / "up"
    assert not p.folder("up", cfg).exists()
    assert list(parent.iterdir()) == []
    p.stages["up"] = Stage("up", "data", ("maps",), (), ("up.py",), _write("up"))
    p.ensure("down", cfg, log=lambda s: None)
    assert (p.folder("up", cfg) / "up.txt").read_text() == "up"


def test_killed_process_leaves_nothing_finished(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from pipeline.cache import Pipeline, Stage
        from pipeline.config import load_config
        def slow(cfg, inputs, out):
            (out / "part").write_text("x")
            print("writing", flush=True)
            time.sleep(float(sys.argv[1]))
            (out / "done").write_text("y")
        p = Pipeline({{"s": Stage("s", "data", ("maps",), (), ("cache.py",), slow)}},
                     root=Path({str(tmp_path)!r}))
        p.ensure("s", load_config("smoke"))
    """)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", script, "60"], stdout=subprocess.PIPE,
                            env=env, text=True)
    assert proc.stdout.readline().strip() == "writing"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    parent = tmp_path / "data" / "s"
    # the killed run's temporary folder and its lock file (a lock no process holds) stay
    assert [p.name for p in parent.iterdir()
            if not p.name.startswith((".tmp-", ".lock-"))] == []
    done = subprocess.run([sys.executable, "-c", script, "0"], env=env, capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    finished = [p for p in parent.iterdir()]
    assert len(finished) == 1 and (finished[0] / "done").is_file()
    assert (finished[0] / "manifest.json").is_file()


def test_racing_runs_on_one_key_do_not_corrupt(tmp_path, code_root):
    p = _pipe(tmp_path, code_root)
    cfg = load_config("smoke")

    runs = []

    def slowish(cfg, inputs, out):
        runs.append(1)
        time.sleep(0.2)
        (out / "up.txt").write_text("up")

    p.stages["up"] = Stage("up", "data", ("maps",), (), ("up.py",), slowish)
    errors = []

    def go():
        try:
            p.ensure("up", cfg, log=lambda s: None)
        except Exception as e:  # pragma: no cover - the assertion below reports it
            errors.append(e)

    threads = [threading.Thread(target=go) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    parent = tmp_path / "data" / "up"
    assert [q.name for q in parent.iterdir()] == [p.key("up", cfg)]   # no lock file left
    assert (p.folder("up", cfg) / "up.txt").read_text() == "up"
    assert len(runs) == 1, "the runs that found the key being computed waited for it"


def test_a_run_waits_for_another_process_computing_its_key(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from pipeline.cache import Pipeline, Stage
        from pipeline.config import load_config
        def slow(cfg, inputs, out):
            print("computing", flush=True)
            time.sleep(float(sys.argv[1]))
            (out / "by").write_text(sys.argv[2])
        p = Pipeline({{"s": Stage("s", "data", ("maps",), (), ("cache.py",), slow)}},
                     root=Path({str(tmp_path)!r}))
        print((p.ensure("s", load_config("smoke"), log=lambda s: print(s, flush=True))
               / "by").read_text(), flush=True)
    """)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    first = subprocess.Popen([sys.executable, "-c", script, "3", "first"], stdout=subprocess.PIPE,
                             env=env, text=True)
    assert first.stdout.readline().strip() == "computing"
    second = subprocess.run([sys.executable, "-c", script, "0", "second"], env=env,
                            capture_output=True, text=True, timeout=60)
    out_first, _ = first.communicate(timeout=60)
    assert first.returncode == 0 and second.returncode == 0, second.stderr
    lines = second.stdout.splitlines()
    assert lines[0].startswith(f"s: waiting for another run (pid {first.pid}) computing")
    assert lines[1].startswith("s: cached")
    assert lines[-1] == "first"            # served the first run's artifact, never computed
    assert "computing" not in lines
    parent = tmp_path / "data" / "s"
    assert len([q for q in parent.iterdir()]) == 1


# which stages' keys each override moves (the smoke config's grid has a learned method)
READS = {
    "maps.count=5": {"maps", "evaluate", "tables", "figures", "headroom", "choices"},
    "maps.base_seed=7": {"maps", "evaluate", "tables", "figures", "headroom", "choices"},
    "maps.size=60.0": {"maps", "train", "select", "evaluate", "tables", "figures", "headroom",
                       "choices"},
    "train.decisions=123": {"train", "select", "evaluate", "tables", "figures", "choices"},
    "select.validation_maps=3": {"select", "evaluate", "tables", "figures", "choices"},
    "evaluate.seeds=3": {"evaluate", "tables", "figures"},
    # the demonstrator's constants retrain (the actors' guide and the margin labels read them);
    # another planner's constants do not
    "planners.nearest_revisit.trace=0.8": {"train", "select", "evaluate", "tables", "figures",
                                           "choices"},
    "planners.nearest_revisit.radius=10.0": {"train", "select", "evaluate", "tables", "figures",
                                             "choices"},
    "planners.cost_utility.w_task=5.0": {"evaluate", "tables", "figures"},
    "evaluate.workers=2": set(),
    "evaluate.shipped_dir=elsewhere": set(),
    "tables.bootstrap=999": {"tables", "figures", "headroom", "choices"},
    "figures.dpi=90": {"figures"},
    "headroom.draws=2": {"headroom", "choices"},
    "headroom.state=belief": {"headroom", "choices"},
    "headroom.workers=1": set(),
    "evaluate.base_seed=5": {"evaluate", "tables", "figures", "headroom", "choices"},
}


@pytest.mark.parametrize("override", sorted(READS))
def test_each_stage_key_hashes_only_what_it_reads(tmp_path, override):
    p = Pipeline(STAGES, tmp_path)
    base, changed = load_config("smoke"), load_config("smoke", [override])
    # (the shipped stage, read only with evaluate.policies=shipped: the next test)
    moved = {n for n in STAGES if n != "shipped" and p.key(n, base) != p.key(n, changed)}
    assert moved == READS[override]


def test_a_stage_key_covers_the_bytes_of_the_files_it_reads(tmp_path):
    """The shipped stage's key follows its bundle's bytes and the config, not the folder."""
    from pipeline.stages.shipped import BUNDLE, FILES, bundle_dir
    cfg = load_config("smoke", ["evaluate.policies=shipped"])
    for root in (tmp_path / "a", tmp_path / "b"):
        d = bundle_dir(cfg, 0, root)
        d.mkdir(parents=True)
        for f in (BUNDLE, *FILES):
            (d / f).write_text(f)
    a, b = Pipeline(STAGES, tmp_path / "a"), Pipeline(STAGES, tmp_path / "b")
    assert a.key("shipped", cfg) == b.key("shipped", cfg)
    assert a.key("evaluate", cfg) == b.key("evaluate", cfg)
    (bundle_dir(cfg, 0, tmp_path / "b") / "policy.pt").write_text("other weights")
    assert a.key("shipped", cfg) != b.key("shipped", cfg)
    assert a.key("evaluate", cfg) != b.key("evaluate", cfg)
    other = load_config("smoke", ["evaluate.policies=shipped", "train.decisions=123"])
    assert a.key("shipped", cfg) != a.key("shipped", other)


def test_each_training_seed_is_its_own_cached_artifact(tmp_path):
    """With train.seeds = [0, 1] the evaluation reads select:0 and select:1; seed 0's training
    and selection keys are those of the one-seed config, so adding seeds retrains nothing."""
    from pipeline.config import with_seed
    p = Pipeline(STAGES, tmp_path)
    one, two = load_config("smoke"), load_config("smoke", ["train.seeds=[0,1]"])
    keys = p.input_keys("evaluate", two)
    assert {"select:0", "select:1"} <= set(keys)
    assert keys["select:0"] == p.key("select", with_seed(one, 0)) == p.key("select", one)
    assert keys["select:1"] != keys["select:0"]
    assert p.key("train", with_seed(two, 1)) != p.key("train", one)
    assert set(p.input_keys("figures", two)) >= {"train:0", "train:1", "select:0", "select:1"}
    # baselines alone read no policy
    base = load_config("smoke", ["evaluate.methods=[nearest]", "evaluate.sweeps=[]"])
    assert not any(k.startswith(("select", "train")) for k in p.input_keys("evaluate", base))
