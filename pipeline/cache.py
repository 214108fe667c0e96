"""Stage keys, atomic artifact folders, manifests and `status`.

A stage declares the config sections it reads, the stages it consumes and the source files it runs.
Its key is a hash of those three things (its inputs contributing their own keys), so a change to a
stage's config or code moves its key and every key downstream of it, while a change to a downstream
stage's config leaves upstream keys untouched.

A stage run writes into `<root>/<area>/<stage>/.tmp-<key>-<pid>-<nonce>/` and renames that folder to
`<key>/` only once `manifest.json` is in it, so an interrupted run never leaves a folder that looks
finished. Runs on one machine take a lock per key (`.lock-<key>`, `flock`): a second run of a
stage whose key another run is computing waits for it and is then served the finished folder,
so an hour of training is not done twice and two trainings never share one `.work-<key>/`
checkpoint folder. Runs that still race (another machine on a shared disk) are safe: the first
rename wins and the loser discards its copy. A `<key>/` folder without a manifest (left by hand
or by an older version) is removed before the stage runs again.

The manifest holds the SHA-256 of every file of the artifact (as DVC does). Before an artifact is
served from the cache or read by a later stage, its files are checked against it, once per run
and artifact: a file edited, cut short or missing stops the run with one line naming it
(`CacheError`; remove the folder to rebuild that stage). Manifests written before hashes were
recorded are served unverified.
"""

import contextlib
import hashlib
import json
import os
import secrets
import shutil
import sys
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Callable, Iterator

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: runs race, which the renames make safe
    fcntl = None

from pipeline.config import Config, section

PACKAGE_ROOT = Path(__file__).resolve().parent
LIBRARIES = ("gtsam", "numpy", "scipy", "pandas", "torch", "torch_geometric", "omegaconf",
             "matplotlib")
KEY_LENGTH = 16


class CacheError(RuntimeError):
    """A cached artifact does not match its manifest: the message names the file, one line."""


@dataclass(frozen=True)
class Stage:
    """A cached pipeline step.

    run(cfg, inputs, out) reads the artifact folders of its inputs (a dict name -> Path) and writes
    its own artifacts into `out`; it must not write anywhere else. A resumable stage gets a fourth
    argument, `work`: a folder `.work-<key>` beside the artifacts that survives an interrupted
    run (for checkpoints) and is removed once the stage has finished.
    """
    name: str
    area: str                      # "data" or "results"
    sections: tuple[str, ...]      # config sections it reads, dotted ("maps", "sim.sonar")
    # Names of the stages whose artifacts it reads, or a function of the config giving them
    # (the evaluation reads the trained policy only when a learned method is in its grid).
    inputs: tuple[str, ...] | Callable[[Config], tuple[str, ...]]
    code: tuple[str, ...]          # source files or folders, relative to the package root
    run: Callable[..., None]
    resumable: bool = False
    # Runs of other stages under other configs that this stage also reads, as
    # {label: (stage name, config)}: e.g. the maps stage for the extra map sets of the evaluation
    # grid. They get their own keys and folders and enter this stage's key and inputs by label.
    variants: Callable[[Config], dict] | None = None
    # Dotted config keys that cannot change the output (how it is executed: worker counts, a
    # cluster address) and so stay out of the key.
    exclude: tuple[str, ...] = ()
    # Where the human-facing copy of the artifacts goes: "<publish>/<config name>/" (or None).
    publish: str | None = None
    # Files outside the cache that it reads (committed inputs, e.g. shipped policies), as a
    # function of the config and the pipeline root giving {label: path}: their bytes enter the key.
    reads: Callable[[Config, Path], dict[str, Path]] | None = None


def stage_config(st: Stage, cfg: Config) -> dict:
    """The config sections the stage reads, less its `exclude` keys."""
    out = {s: section(cfg, s) for s in st.sections}
    for dotted in st.exclude:
        head, _, rest = dotted.partition(".")
        node = out.get(head)
        parts = rest.split(".")
        for p in parts[:-1]:
            node = node.get(p) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(parts[-1], None)
    return out


def _hash(obj) -> str:
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()


def code_fingerprint(paths: tuple[str, ...], root: Path | None = None) -> str:
    """Hash of the bytes of the given source files (folders expand to their *.py, sorted)."""
    root = root or PACKAGE_ROOT
    files: list[Path] = []
    for rel in paths:
        p = root / rel
        if p.is_dir():
            files.extend(sorted(p.rglob("*.py")))
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"stage code path {rel!r} does not exist under {root}")
    h = hashlib.sha256()
    for f in sorted(set(files)):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


class Pipeline:
    """The stages of the pipeline and the folder their artifacts live in."""

    def __init__(self, stages: dict[str, Stage], root: Path, code_root: Path | None = None):
        self.stages = stages
        self.root = Path(root)
        self.code_root = code_root or PACKAGE_ROOT
        self._verified: set[Path] = set()   # artifact folders checked in this run

    # -- keys ------------------------------------------------------------------------------------
    def key_material(self, name: str, cfg: Config) -> dict:
        st = self.stages[name]
        material = {
            "stage": name,
            "config": self.config_of(name, cfg),
            "inputs": self.input_keys(name, cfg),
            "code": code_fingerprint(st.code, self.code_root),
        }
        if st.reads is not None:
            material["reads"] = self.read_hashes(name, cfg)
        return material

    def read_hashes(self, name: str, cfg: Config) -> dict[str, str]:
        """SHA-256 of each file the stage reads from outside the cache; a missing one is a
        CacheError naming it."""
        out = {}
        for label, path in sorted(self.stages[name].reads(cfg, self.root).items()):
            if not Path(path).is_file():
                raise CacheError(f"{self._shown(Path(path))}: missing ({name} reads it)")
            out[label] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        return out

    def config_of(self, name: str, cfg: Config) -> dict:
        return stage_config(self.stages[name], cfg)

    def _variants(self, name: str, cfg: Config) -> dict:
        st = self.stages[name]
        return st.variants(cfg) if st.variants is not None else {}

    def inputs_of(self, name: str, cfg: Config) -> tuple[str, ...]:
        ins = self.stages[name].inputs
        return tuple(ins(cfg)) if callable(ins) else tuple(ins)

    def input_keys(self, name: str, cfg: Config) -> dict:
        keys = {i: self.key(i, cfg) for i in self.inputs_of(name, cfg)}
        for label, (stage, vcfg) in self._variants(name, cfg).items():
            keys[label] = self.key(stage, vcfg)
        return keys

    def input_folders(self, name: str, cfg: Config) -> dict:
        folders = {i: self.folder(i, cfg) for i in self.inputs_of(name, cfg)}
        for label, (stage, vcfg) in self._variants(name, cfg).items():
            folders[label] = self.folder(stage, vcfg)
        for folder in folders.values():
            self.verify(folder)
        if self.stages[name].reads is not None:   # the files it reads, by label, beside them
            folders.update(self.stages[name].reads(cfg, self.root))
        return folders

    def verify(self, folder: Path) -> None:
        """Check the files of a finished artifact against the hashes of its manifest."""
        folder = Path(folder)
        if folder in self._verified:
            return
        manifest = folder / "manifest.json"
        try:
            recorded = json.loads(manifest.read_text()).get("files")
        except (OSError, ValueError) as err:
            raise CacheError(f"{self._shown(manifest)}: unreadable manifest ({err}); remove "
                             f"{self._shown(folder)} to rebuild it") from None
        if recorded is not None:
            actual = file_hashes(folder)
            for rel in sorted(set(recorded) | set(actual)):
                if recorded.get(rel) != actual.get(rel):
                    what = "is missing" if rel not in actual else (
                        "is not in its manifest" if rel not in recorded else
                        "differs from its manifest (edited or cut short)")
                    raise CacheError(f"{self._shown(folder / rel)}: {what}; remove "
                                     f"{self._shown(folder)} to rebuild it")
        self._verified.add(folder)

    def key(self, name: str, cfg: Config) -> str:
        return _hash(self.key_material(name, cfg))[:KEY_LENGTH]

    def folder(self, name: str, cfg: Config) -> Path:
        return self.root / self.stages[name].area / name / self.key(name, cfg)

    def is_cached(self, name: str, cfg: Config) -> bool:
        return (self.folder(name, cfg) / "manifest.json").is_file()

    def upstream(self, name: str, cfg: Config) -> list[str]:
        """`name` and every stage it depends on under `cfg`, inputs first."""
        order: list[str] = []

        def visit(n: str) -> None:
            for i in self.inputs_of(n, cfg):
                visit(i)
            if n not in order:
                order.append(n)

        visit(name)
        return order

    # -- running ---------------------------------------------------------------------------------
    def ensure(self, name: str, cfg: Config, log=print, publish: bool = True) -> Path:
        """Run `name` and what it needs, each only if not cached; the artifact folder of `name`
        (the one written or served, under the key computed when its run began, even if a
        source file was edited while it ran). `publish=False` leaves the human-facing copies
        (`<publish>/<config name>/`) as they are."""
        done = {}
        for n in self.upstream(name, cfg):
            for stage, vcfg in self._variants(n, cfg).values():
                self.ensure(stage, vcfg, log, publish)
            done[n] = self._ensure_one(n, cfg, log)
            now = self.folder(n, cfg) if n != name else done[n]
            if now != done[n]:   # the stages after it would look for it under the new key
                raise CacheError(
                    f"{n}: a file its key hashes changed while it ran (key {done[n].name} -> "
                    f"{now.name}); {self._shown(done[n])} holds the run under the old key: undo "
                    f"the edit and rerun to go on from it, or rerun to recompute under the new one")
            if self.stages[n].publish and publish:
                self.publish(n, cfg, log, src=done[n])
        return done[name]                 # upstream(name) ends with name

    def publish(self, name: str, cfg: Config, log=print, src: Path | None = None) -> Path:
        """Copy a finished stage's files (`src`, by default its folder under the current key)
        to <root>/<publish>/<config name>/, replacing what was there only once the new copy is
        complete."""
        src = src or self.folder(name, cfg)
        dst = self.root / self.stages[name].publish / cfg.name
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.parent / f".tmp-{cfg.name}-{os.getpid()}-{secrets.token_hex(4)}"
        shutil.copytree(src, tmp)
        old = dst.parent / f".old-{cfg.name}-{os.getpid()}-{secrets.token_hex(4)}"
        with _locked(dst.parent / f".lock-{cfg.name}", lambda pid: None):
            if dst.exists():
                os.rename(dst, old)
            os.rename(tmp, dst)
        shutil.rmtree(old, ignore_errors=True)
        log(f"{name}: published to {self._shown(dst)}")
        return dst

    def _ensure_one(self, name: str, cfg: Config, log) -> Path:
        final = self.folder(name, cfg)
        if self._serve_cached(name, final, log):
            return final
        final.parent.mkdir(parents=True, exist_ok=True)

        def waiting(pid: str) -> None:
            log(f"{name}: waiting for another run (pid {pid or '?'}) computing "
                f"{self._shown(final)}")

        with _locked(final.parent / f".lock-{final.name}", waiting):
            if self._serve_cached(name, final, log):   # the run waited for finished it
                return final
            return self._run_one(name, cfg, final, log)

    def _serve_cached(self, name: str, final: Path, log) -> bool:
        """Whether `final` is a finished artifact (checked against its manifest, then served)."""
        if not (final / "manifest.json").is_file():
            return False
        self.verify(final)
        log(f"{name}: cached, {self._shown(final)}")
        return True

    def _run_one(self, name: str, cfg: Config, final: Path, log) -> Path:
        st = self.stages[name]
        _remove_stale_tmp(final.parent)
        if final.exists():  # no manifest: never finished, so nothing in it can be trusted
            log(f"{name}: removing {self._shown(final)}, which has no manifest")
            shutil.rmtree(final)
        tmp = final.parent / f".tmp-{final.name}-{os.getpid()}-{secrets.token_hex(4)}"
        tmp.mkdir()
        started = time.time()
        try:
            inputs = self.input_folders(name, cfg)
            work = final.parent / f".work-{final.name}"
            if st.resumable:
                work.mkdir(exist_ok=True)
                if any(work.iterdir()):
                    log(f"{name}: resuming from {self._shown(work)}")
                st.run(cfg, inputs, tmp, work)
            else:
                st.run(cfg, inputs, tmp)
            manifest = {
                "stage": name,
                "key": final.name,
                "config_name": cfg.name,
                "config": self.config_of(name, cfg),
                "inputs": self.input_keys(name, cfg),
                "code": code_fingerprint(st.code, self.code_root),
                "libraries": library_versions(),
                "python": sys.version.split()[0],
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
                "seconds": round(time.time() - started, 3),
                "files": file_hashes(tmp),
            }
            if st.reads is not None:
                manifest["reads"] = self.read_hashes(name, cfg)
            (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
            try:
                os.rename(tmp, final)
            except OSError:
                if not (final / "manifest.json").is_file():
                    raise
                shutil.rmtree(tmp, ignore_errors=True)  # a concurrent run finished it first
            if st.resumable:
                shutil.rmtree(work, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        log(f"{name}: done in {time.time() - started:.1f} s, {self._shown(final)}")
        return final

    def _shown(self, p: Path) -> str:
        try:
            return str(p.resolve().relative_to(Path.cwd().resolve()))
        except ValueError:
            return str(p)

    def status(self, cfg: Config, only_as_variants: tuple[str, ...] = ()
               ) -> list[tuple[str, str, bool, Path]]:
        """(label, key, cached, folder) of every stage, and of the variants stages read; the
        stages in `only_as_variants` (run per training seed) are listed only as variants."""
        out = []
        for n in self.stages:
            for label, (stage, vcfg) in self._variants(n, cfg).items():
                out.append((label, self.key(stage, vcfg), self.is_cached(stage, vcfg),
                            self.folder(stage, vcfg)))
            if n not in only_as_variants:
                out.append((n, self.key(n, cfg), self.is_cached(n, cfg), self.folder(n, cfg)))
        return out


def file_hashes(folder: Path) -> dict[str, str]:
    """SHA-256 of every file under `folder` but its manifest, by relative path."""
    out = {}
    for p in sorted(Path(folder).rglob("*")):
        if p.is_file() and p.name != "manifest.json":
            h = hashlib.sha256()
            with open(p, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
            out[p.relative_to(folder).as_posix()] = h.hexdigest()
    return out


@contextlib.contextmanager
def _locked(path: Path, waiting: Callable[[str], None]) -> Iterator[None]:
    """Hold an exclusive `flock` on the file `path`, removed again when we are done. If another
    process holds it, `waiting` is called with the pid that process wrote into it and we block.
    A lock taken on a file its holder has just removed is no lock (a newcomer would create and
    lock a new one), so it is taken again until the file we locked is the one at `path`. The
    kernel drops a lock when its holder dies: a killed run never blocks the next one."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    told = False
    while True:
        f = open(path, "a+")
        try:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                if not told:
                    f.seek(0)
                    waiting(f.read().strip())
                    told = True
                fcntl.flock(f, fcntl.LOCK_EX)   # Ctrl-C while waiting ends here
            try:
                same = os.stat(path).st_ino == os.fstat(f.fileno()).st_ino
            except FileNotFoundError:
                same = False
        except BaseException:
            f.close()
            raise
        if same:
            break
        f.close()
    try:
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        yield
    finally:
        path.unlink(missing_ok=True)
        f.close()   # closing drops the lock


def _remove_stale_tmp(parent: Path) -> None:
    """Remove temporary folders left by runs that were killed (their process is gone)."""
    for p in parent.glob(".tmp-*"):
        try:
            pid = int(p.name.split("-")[2])
        except (IndexError, ValueError):
            continue
        if not _pid_alive(pid):
            shutil.rmtree(p, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def library_versions() -> dict[str, str]:
    out = {}
    for lib in LIBRARIES:
        try:
            out[lib] = metadata.version(lib.replace("_", "-"))
        except metadata.PackageNotFoundError:
            out[lib] = "absent"
    return out
