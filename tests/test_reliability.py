"""Hostile but fair inputs: each reproduction ends in one clear line or a correct result.

Hangs are bounded by subprocess timeouts, never by timed assertions."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from pipeline.cache import CacheError, Pipeline, Stage
from pipeline.config import ConfigError, load_config
from pipeline.stages import STAGES
from pipeline.stages import train as train_stage
from pipeline.stages.maps import MapsFileError, load as load_maps
from tests.conftest import quick_training

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")


def _cli(cwd, *args, timeout=120, **kw):
    return subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=cwd, env=ENV,
                          capture_output=True, text=True, timeout=timeout, **kw)


def _one_line(proc, prefix):
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "%|" not in ln]
    assert "Traceback" not in proc.stderr, proc.stderr
    assert len(lines) == 1 and lines[0].startswith(prefix), proc.stderr
    return lines[0]


# 1, 8, 9: configs that hung or crashed end in one line, before any work --------------------------
@pytest.mark.parametrize("overrides, needle", [
    (["maps.size=1e20"], "config error: maps.size"),
    (["maps.size=1e300"], "config error: maps.size"),
    (["maps.robots=4", "maps.start_min_distance=7"], "config error: maps.start_min_distance"),
    (["maps.landmark_radius=1e-300", "maps.min_spacing=1e-200"], "config error: maps.landm"),
    (["evaluate.workers=100000"], "config error: evaluate.workers"),
    (["sim.mapping.cell=1e-300"], "config error: sim.mapping.cell"),
    (["tables.bootstrap=1000000000000"], "config error: tables.bootstrap"),
    (["evaluate.methods=[]"], "config error: evaluate.methods"),
    (["evaluate.methods=[]", "evaluate.sweeps=[]"], "config error: evaluate.methods"),
])
def test_bad_configs_end_in_one_line(tmp_path, overrides, needle):
    proc = _cli(tmp_path, "maps", "--config", "smoke", *overrides, timeout=60)
    assert proc.returncode == 2
    _one_line(proc, needle)
    assert list(tmp_path.iterdir()) == []


def test_unplaceable_team_fails_fast_with_the_keys_to_change(tmp_path):
    """Accepted by validation (no closed form covers the landmarks), bounded in draws and
    time: one line naming the keys, exit 2, nothing finished."""
    proc = _cli(tmp_path, "maps", "--config", "smoke", "maps.start_clearance=30", timeout=120)
    assert proc.returncode == 2
    line = _one_line(proc, "maps error: maps.robots = 3")
    assert "maps.start_max_distance" in line
    assert not any((tmp_path / "data" / "maps").glob("[0-9a-f]*"))


def test_config_must_be_a_name_and_list_elements_can_be_overridden():
    with pytest.raises(ConfigError, match="not a path"):
        load_config("../conf/smoke")
    cfg = load_config("smoke", ["evaluate.sweeps[0].methods=[nearest]"])
    assert cfg.evaluate.sweeps[0].methods == ["nearest"]
    with pytest.raises(ConfigError, match=r"evaluate.sweeps\[9\].methods: evaluate.sweeps has"):
        load_config("smoke", ["evaluate.sweeps[9].methods=[nearest]"])
    with pytest.raises(ConfigError, match="is not a method"):
        load_config("smoke", ["evaluate.sweeps[0].methods=[bogus]"])


# 2: the cache verifies what it serves ----------------------------------------------------------
@pytest.fixture
def smoke_copy(smoke_outputs, tmp_path):
    root, cfg = smoke_outputs
    dst = tmp_path / "root"
    shutil.copytree(root, dst)
    return Pipeline(STAGES, root=dst), cfg


def test_manifest_records_the_hash_of_every_file(smoke_outputs):
    root, cfg = smoke_outputs
    pipe = Pipeline(STAGES, root=root)
    folder = pipe.folder("evaluate", cfg)
    files = json.loads((folder / "manifest.json").read_text())["files"]
    assert set(files) == {"episodes.csv", "decisions.csv", "policies.json"}
    pipe.verify(folder)


def test_a_cut_episodes_csv_stops_tables_naming_the_file(smoke_copy):
    pipe, cfg = smoke_copy
    ev = pipe.folder("evaluate", cfg) / "episodes.csv"
    ev.write_text("\n".join(ev.read_text().splitlines()[:5]) + "\n")
    shutil.rmtree(pipe.folder("tables", cfg))
    with pytest.raises(CacheError, match=r"evaluate/.*/episodes.csv: differs from its manifest"):
        pipe.ensure("tables", cfg, log=lambda s: None)
    assert not pipe.folder("tables", cfg).exists()


def test_no_publish_leaves_the_published_tables_as_they_are(smoke_copy):
    pipe, cfg = smoke_copy
    published = pipe.root / "results" / cfg.name / "metrics.json"
    before = published.read_bytes()
    screen = ("tables", "--config", cfg.name, "tables.bootstrap=101")
    proc = _cli(pipe.root, *screen, "--no-publish")
    assert proc.returncode == 0, proc.stderr
    folder = pipe.folder("tables", load_config(cfg.name, ["tables.bootstrap=101"]))
    assert f"tables: not published; the files are in {folder.relative_to(pipe.root)}/" \
        in proc.stdout
    assert published.read_bytes() == before
    assert (folder / "metrics.json").read_bytes() != before   # another bootstrap, other bounds
    proc = _cli(pipe.root, *screen)   # now cached, and published
    assert proc.returncode == 0, proc.stderr
    assert published.read_bytes() == (folder / "metrics.json").read_bytes()


def test_a_swapped_policy_stops_select_naming_the_file(smoke_copy):
    pipe, cfg = smoke_copy
    train = pipe.folder("train", cfg)
    snap = sorted((train / "snapshots").glob("*.pt"))[0]
    shutil.copyfile(snap, train / "policy.pt")
    shutil.rmtree(pipe.folder("select", cfg))
    with pytest.raises(CacheError, match=r"train/.*/policy.pt: differs"):
        pipe.ensure("select", cfg, log=lambda s: None)


def test_a_truncated_maps_file_is_named_not_a_traceback(smoke_copy, tmp_path):
    pipe, cfg = smoke_copy
    maps = pipe.folder("maps", cfg) / "maps.json"
    maps.write_text(maps.read_text()[:100])
    with pytest.raises(CacheError, match="maps.json: differs"):
        pipe.ensure("maps", cfg, log=lambda s: None)
    proc = _cli(pipe.root, "evaluate", "--config", "smoke", timeout=120)
    assert proc.returncode == 2
    _one_line(proc, "cache error: data/maps/")


def _edit_map(folder, edit):
    path = folder / "maps.json"
    doc = json.loads(path.read_text())
    edit(doc["maps"][0])
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("edit, needle", [
    (lambda m: m["starts"][0].__setitem__(0, m["landmarks"][0][0]) or
     m["starts"][0].__setitem__(1, m["landmarks"][0][1]), "lies on a landmark"),
    (lambda m: m["starts"][1].__setitem__(0, -5.0), "outside the area"),
])
def test_loaded_maps_are_validated(smoke_outputs, tmp_path, edit, needle):
    """Even with a manifest made to match (hashes checked first), a map whose start sits on a
    landmark or outside the area is refused when loaded, naming the map."""
    root, cfg = smoke_outputs
    src = Pipeline(STAGES, root=root).folder("maps", cfg)
    folder = tmp_path / "maps"
    shutil.copytree(src, folder)
    _edit_map(folder, edit)
    with pytest.raises(MapsFileError, match=f"map 0: .*{needle}"):
        load_maps(folder)


# 3: training keeps its snapshots through a kill in any phase -----------------------------------
def test_a_kill_during_the_evidence_step_keeps_every_snapshot(tmp_path, monkeypatch):
    cfg = quick_training("train.snapshot_every=4", "train.workers=1")
    work, out1, out2 = tmp_path / "work", tmp_path / "a", tmp_path / "b"
    for p in (work, out1, out2):
        p.mkdir()
    real = train_stage.evidence

    def killed(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_stage, "evidence", killed)
    with pytest.raises(KeyboardInterrupt):
        train_stage.run(cfg, {}, out1, work)
    snaps = sorted(p.name for p in (work / "snapshots").glob("*.pt"))
    assert snaps, "the run should have kept snapshots"
    monkeypatch.setattr(train_stage, "evidence", real)
    train_stage.run(cfg, {}, out2, work)        # the resumed run: checkpoint done
    assert sorted(p.name for p in (out2 / "snapshots").glob("*.pt")) == snaps
    torch.load(out2 / "policy.pt", weights_only=True)


# 4: a folder without manifest no longer blocks -------------------------------------------------
def test_a_folder_without_manifest_is_replaced(tmp_path):
    (tmp_path / "code").mkdir()
    (tmp_path / "code" / "s.py").write_text("# s\n")

    def run(cfg, inputs, out):
        (out / "x.txt").write_text("fresh")

    pipe = Pipeline({"s": Stage("s", "data", ("maps",), (), ("s.py",), run)}, root=tmp_path,
                    code_root=tmp_path / "code")
    cfg = load_config("smoke")
    stale = pipe.folder("s", cfg)
    stale.mkdir(parents=True)
    (stale / "junk.txt").write_text("half")
    pipe.ensure("s", cfg, log=lambda s: None)
    assert sorted(p.name for p in stale.iterdir()) == ["manifest.json", "x.txt"]


def test_a_source_edited_while_its_stage_runs_stops_the_next_stage_naming_both_keys(tmp_path):
    """The run's output stays under the key of its start; the stage after it, whose input key
    now moved, is not run against a folder that does not exist."""
    (tmp_path / "code").mkdir()
    src = tmp_path / "code" / "a.py"
    src.write_text("# a\n")

    def run_a(cfg, inputs, out):
        (out / "x.txt").write_text("a")
        src.write_text("# a, edited\n")

    def run_b(cfg, inputs, out):
        raise AssertionError("b must not run")

    pipe = Pipeline({"a": Stage("a", "data", ("maps",), (), ("a.py",), run_a),
                     "b": Stage("b", "results", ("maps",), ("a",), (), run_b)}, root=tmp_path,
                    code_root=tmp_path / "code")
    cfg = load_config("smoke")
    old = pipe.folder("a", cfg)
    with pytest.raises(CacheError, match="changed while it ran") as err:
        pipe.ensure("b", cfg, log=lambda s: None)
    assert old.name in str(err.value) and pipe.folder("a", cfg).name in str(err.value)
    assert (old / "manifest.json").is_file()


# 5: interrupts end workers and leave nothing behind -------------------------------------------
def _children(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def _alive(pids) -> set[int]:
    alive = set()
    for p in pids:
        try:
            state = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(p)
    return alive


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130),
                                       (signal.SIGKILL, -9)])
def test_an_interrupted_evaluation_leaves_no_workers_and_no_folder(tmp_path, sig, code):
    args = ["evaluate", "--config", "smoke", "evaluate.workers=2", "sim.episode.max_steps=300",
            "evaluate.methods=[nearest,em]", "evaluate.sweeps=[]", "evaluate.map_sets=[]",
            "evaluate.seeds=4"]
    # the run gets SIGINT's default disposition, as from a terminal: a test suite started in the
    # background (`cmd &` without job control) passes SIGINT on as ignored, and Python then keeps
    # ignoring it, so the run would finish with exit 0
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", *args], cwd=tmp_path, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    workers: set[int] = set()
    deadline = time.monotonic() + 90
    while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
        workers |= _children(proc.pid)   # the spawn pool: a resource tracker and the workers
        time.sleep(0.2)
    time.sleep(1.0)
    assert proc.poll() is None and workers, "the evaluation should be running with workers"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    if sig != signal.SIGKILL:
        assert "Traceback" not in err
        assert err.strip().splitlines()[-1].startswith(("terminated:", "interrupted:"))
    gone = time.monotonic() + 30
    while _alive(workers) and time.monotonic() < gone:
        time.sleep(0.2)
    assert not _alive(workers), "workers outlived the run"
    ev = tmp_path / "results" / "evaluate"
    # a killed run leaves its temporary folder (removed by the next run) and, after SIGKILL,
    # its key's lock file, which no process holds any more
    left = (".tmp-", ".lock-") if sig == signal.SIGKILL else (".tmp-",)
    assert not [p for p in ev.iterdir() if not p.name.startswith(left)] if ev.exists() \
        else True


# 7: diff checks BASE first -------------------------------------------------------------------
def test_diff_with_a_bad_base_stops_before_any_work(tmp_path, monkeypatch):
    """The command's main in this process: it exits with one line (SystemExit with a message:
    the interpreter prints it to stderr and exits 1)."""
    from pipeline import __main__ as cli
    monkeypatch.chdir(tmp_path)
    for extra in ([], ["--reference"]):
        with pytest.raises(SystemExit) as stop:
            cli.main(["diff", "--config", "smoke", "--base", "nope", *extra])
        line = stop.value.code
        assert isinstance(line, str) and line.startswith("diff: ") and "\n" not in line, line
        assert not (tmp_path / "results").exists() and not (tmp_path / "data").exists()


# 8: tracebacks where a line is due -----------------------------------------------------------
def test_status_into_a_closed_pipe_is_quiet(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "status", "--config", "smoke"],
                            cwd=tmp_path, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()                       # the reader is gone before anything is written
    err = proc.stderr.read()
    proc.wait(timeout=60)
    assert proc.returncode == 0 and err == "", err


def test_an_unwritable_results_folder_is_one_line(tmp_path, monkeypatch, capsys):
    from pipeline import __main__ as cli

    def denied(self, name, cfg, log=print, publish=True):
        raise PermissionError(13, "Permission denied", str(tmp_path / "results" / "tables"))

    monkeypatch.setattr(Pipeline, "ensure", denied)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["tables", "--config", "smoke"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("cannot write ") and "Permission denied" in err[0]
