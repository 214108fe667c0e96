"""shipped: a committed policy of one training seed, in place of training it.

`python -m pipeline ship --config NAME` copies, for every seed of `train.seeds`, the selected
policy and what the figures read from its training run into
`<evaluate.shipped_dir>/NAME/seed_<s>/` (NAME: evaluate.shipped_config, else the config's own
name; a bundle, small enough to commit): policy.pt,
train_log.csv.gz, heldout.json (the selection's learning evidence), selection.csv and bundle.json
(the train and select keys and code fingerprints that produced it, the config they read, the
SHA-256 of each file).

With `evaluate.policies=shipped` the evaluation and the figures read this stage instead of
select and train. The stage checks the bundle's files against bundle.json and the config its
policy was trained with against the running config (a mismatch names the first key that
differs; a key added to the schema since, at its default, matches), then writes policy.pt,
train_log.csv, heldout.json and selection.csv: the file names the evaluation and the figures
read from select and train. Its key covers the bundle's bytes.
"""

import gzip
import hashlib
import json
import os
import secrets
import shutil
from pathlib import Path

from pipeline.cache import CacheError, Pipeline, Stage, stage_config
from pipeline.config import Config, ConfigError, with_seed
from pipeline.stages import select as select_stage
from pipeline.stages.train import one_seed

FILES = ("policy.pt", "train_log.csv.gz", "heldout.json", "selection.csv")
BUNDLE = "bundle.json"


def bundle_name(cfg: Config) -> str:
    """The config whose bundles `cfg` reads and writes: evaluate.shipped_config, or its own."""
    return cfg.evaluate.shipped_config or cfg.name


def bundle_dir(cfg: Config, seed: int, root: Path) -> Path:
    return Path(root) / cfg.evaluate.shipped_dir / bundle_name(cfg) / f"seed_{seed}"


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def ship(cfg: Config, pipe: Pipeline, log=print) -> list[Path]:
    """Select (training first where not cached) each seed's policy and write its bundle;
    the bundles' folders."""
    out = []
    for s in cfg.train.seeds:
        cs = with_seed(cfg, s)
        sel = pipe.ensure("select", cs, log)
        train = pipe.folder("train", cs)
        dst = bundle_dir(cs, s, pipe.root)
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.parent / f".tmp-{dst.name}-{os.getpid()}-{secrets.token_hex(4)}"
        tmp.mkdir()
        try:
            for f in ("policy.pt", "heldout.json", "selection.csv"):
                shutil.copyfile(sel / f, tmp / f)
            # mtime=0: the same log gives the same bytes, so a reshipped bundle diffs clean
            with open(train / "train_log.csv", "rb") as src, \
                    gzip.GzipFile(tmp / "train_log.csv.gz", "wb", mtime=0) as gz:
                shutil.copyfileobj(src, gz)
            manifests = {st: json.loads((folder / "manifest.json").read_text())
                         for st, folder in (("train", train), ("select", sel))}
            evidence = json.loads((sel / "heldout.json").read_text())
            bundle = {
                "config_name": bundle_name(cfg), "seed": s,
                **{st: {k: m[k] for k in ("key", "code", "started", "seconds")}
                   for st, m in manifests.items()},
                "selected": evidence.get("selected"),
                "config": stage_config(select_stage.STAGE, cs),
                "libraries": manifests["select"]["libraries"],
                "files": {f: _sha(tmp / f) for f in FILES},
            }
            (tmp / BUNDLE).write_text(json.dumps(bundle, indent=1, sort_keys=True) + "\n")
            if dst.exists():
                shutil.rmtree(dst)
            os.rename(tmp, dst)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        log(f"ship: seed {s} -> {os.path.relpath(dst, pipe.root)} "
            f"(select {manifests['select']['key']}, {evidence.get('selected')})")
        out.append(dst)
    return out


def reads(cfg: Config, root: Path) -> dict[str, Path]:
    d = bundle_dir(cfg, one_seed(cfg), root)
    if not (d / BUNDLE).is_file():
        raise CacheError(f"evaluate.policies=shipped: no shipped policy of config {bundle_name(cfg)}, "
                         f"seed {one_seed(cfg)} ({d / BUNDLE} is missing); write one with "
                         f"`python -m pipeline ship --config {bundle_name(cfg)}`, or drop "
                         f"evaluate.policies=shipped to train")
    return {f: d / f for f in (BUNDLE, *FILES)}


MISSING = object()


def _first_difference(shipped, now, default, prefix: str = "") -> tuple[str, object, object] | None:
    """The first dotted key whose value differs between the bundle's config and the running
    one. A key the bundle does not record was added to the schema after it was shipped: it
    matches while the running value is the schema's default (new keys default to the old
    behaviour)."""
    if isinstance(shipped, dict) and isinstance(now, dict):
        for k in sorted(set(shipped) | set(now)):
            d = _first_difference(shipped.get(k, MISSING), now.get(k, MISSING),
                                  default.get(k, MISSING) if isinstance(default, dict) else MISSING,
                                  f"{prefix}.{k}" if prefix else k)
            if d:
                return d
        return None
    if shipped is MISSING and now == default:
        return None
    return None if shipped == now else (prefix, "(absent)" if shipped is MISSING else shipped,
                                        "(absent)" if now is MISSING else now)


def check_bundle(cfg: Config, where: Path) -> None:
    """That the bundle in `where` is intact (its files match bundle.json) and was trained with
    the config `cfg` (one seed); a CacheError or ConfigError naming what differs otherwise."""
    bundle = json.loads((where / BUNDLE).read_text())
    for f in FILES:
        if _sha(where / f) != bundle["files"].get(f):
            raise CacheError(f"{where / f}: differs from {BUNDLE} (edited or cut short); ship "
                             f"it again with `python -m pipeline ship --config {bundle_name(cfg)}`")
    diff = _first_difference(bundle["config"], stage_config(select_stage.STAGE, cfg),
                             stage_config(select_stage.STAGE, Config()))
    if diff:
        key, shipped, now = diff
        raise ConfigError(f"evaluate.policies=shipped: the policy in {where} was trained with "
                          f"{key} = {shipped}, this config has {now}; drop "
                          f"evaluate.policies=shipped to train one for this config")


def run(cfg: Config, inputs: dict, out: Path) -> None:
    check_bundle(cfg, Path(inputs[BUNDLE]).parent)
    for f in ("policy.pt", "heldout.json", "selection.csv", BUNDLE):
        shutil.copyfile(inputs[f], out / f)
    with gzip.open(inputs["train_log.csv.gz"], "rb") as gz, open(out / "train_log.csv", "wb") as f:
        shutil.copyfileobj(gz, f)


# The config select reads: a bundle served from the cache was checked against this config.
STAGE = Stage(name="shipped", area="results", sections=select_stage.STAGE.sections, inputs=(),
              code=("stages/shipped.py",), run=run, reads=reads,
              exclude=select_stage.STAGE.exclude)
