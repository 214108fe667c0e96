"""`python -m pipeline STAGE [--config NAME] [key=value ...]`.

Exit codes: 0 done, 1 a stage failed, 2 bad command line, config or cached artifact (one line on
stderr), 130 interrupted (SIGINT), 143 terminated (SIGTERM). An interrupted stage removes its
temporary folder and ends its workers; what it had finished stays cached.
"""

import argparse
import errno
import os
import shutil
import signal
import sys
from pathlib import Path

from pipeline.config import ConfigError, available_configs, load_config

COMMANDS = ("maps", "train", "select", "evaluate", "tables", "figures", "all", "status", "diff",
            "bench", "ship", "ablation", "headroom", "choices", "imitate")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__.splitlines()[0])
    ap.add_argument("command", choices=COMMANDS)
    ap.add_argument("--config", default="paper",
                    help=f"config name in pipeline/conf/ ({', '.join(available_configs())})")
    ap.add_argument("overrides", nargs="*", metavar="key=value")
    ap.add_argument("--base", default="HEAD", help="diff: the commit to compare with")
    ap.add_argument("--reference", action="store_true",
                    help="diff: compare with results/reference/NAME.json at --base")
    ap.add_argument("--against", action="append", default=[], metavar="NAME",
                    help="ablation: a config whose learned policy to compare (repeatable)")
    ap.add_argument("--headroom", action="append", default=[], metavar="KEY",
                    help="imitate: a finished headroom run whose decisions to pool (repeatable)")
    ap.add_argument("--check", action="store_true",
                    help="diff: exit 1 when a metric moved beyond tolerance")
    ap.add_argument("--no-publish", action="store_true",
                    help="leave results/NAME/, paper_figs/NAME/ and docs/figures/ as they are "
                         "(a screen with overrides; the stage folders hold every file)")
    return ap


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every stage cleans up as on Ctrl-C."""


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("interrupted: stopped; finished stages stay cached, the rest was removed",
              file=sys.stderr)
        return 130
    except Terminated:
        print("terminated: stopped; finished stages stay cached, the rest was removed",
              file=sys.stderr)
        return 143
    except BrokenPipeError:
        # the reader went away (e.g. `| head`): nothing more to say, and nowhere to say it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _main(argv: list[str] | None = None) -> int:
    args = _parser().parse_intermixed_args(argv)
    try:
        cfg = load_config(args.config, args.overrides)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        return 2

    from pipeline.cache import CacheError, Pipeline
    from pipeline.sim.world import MapGenerationError
    from pipeline.stages import STAGES
    from pipeline.stages.maps import MapsFileError

    pipe = Pipeline(STAGES, root=Path.cwd())
    try:
        code = _run(args, cfg, pipe)
        sys.stdout.flush()
        return code
    except CacheError as err:
        print(f"cache error: {err}", file=sys.stderr)
        return 2
    except ConfigError as err:   # a config that the artifacts it reads do not fit
        print(f"config error: {err}", file=sys.stderr)
        return 2
    except (MapGenerationError, MapsFileError) as err:
        print(f"maps error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        if err.errno not in (errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC):
            raise
        print(f"cannot write {err.filename or 'the results'}: {err.strerror} (run where the "
              f"repository's data/ and results/ can be written)", file=sys.stderr)
        return 1


PER_SEED = ("train", "select", "shipped")


def _run(args, cfg, pipe) -> int:
    from pipeline.config import with_seed
    from pipeline.stages import STAGES

    publish = not args.no_publish   # the human-facing copies: results/NAME/, paper_figs/NAME/
    if args.command == "status":
        print(f"config {cfg.name}")
        seen = set()
        for name, key, cached, folder in pipe.status(cfg, only_as_variants=PER_SEED):
            if (name.split(":")[0], key) in seen:
                continue   # read by several stages
            seen.add((name.split(":")[0], key))
            where = folder.relative_to(pipe.root)
            print(f"  {name:<12} {key}  {'cached' if cached else 'to run'}  {where}")
        return 0
    if args.command == "diff":
        from pipeline.stages import diff
        return diff.main(cfg, pipe, args.base, args.reference, args.check, args.overrides)
    if args.command == "bench":
        from pipeline.stages import bench
        return bench.main(cfg)
    if args.command == "ablation":
        from pipeline.stages import ablation
        return ablation.main(cfg, pipe, args.against, args.overrides, publish)
    if args.command == "imitate":
        from pipeline.stages import imitate
        return imitate.main(cfg, pipe, args.headroom)
    if args.command == "ship":
        from pipeline.stages import shipped
        shipped.ship(cfg, pipe)
        return 0
    if args.command == "all":
        targets = ["figures"]  # the last stage needs every other one but headroom
    else:
        targets = [args.command]
    for t in targets:
        if t in PER_SEED:   # one run per training seed
            for s in cfg.train.seeds:
                pipe.ensure(t, with_seed(cfg, s), publish=publish)
        else:
            folder = pipe.ensure(t, cfg, publish=publish)
            if not publish and pipe.stages[t].publish:
                print(f"{t}: not published; the files are in {folder.relative_to(pipe.root)}/")
            if t in ("headroom", "choices"):
                print((folder / "table.md").read_text(), end="")
                print(f"{t}: rows in {folder.relative_to(pipe.root)}/"
                      f"{'rows' if t == 'headroom' else 'choices'}.csv", file=sys.stderr)
    ran = {n for t in targets for n in pipe.upstream(t, cfg)}
    if cfg.figures.docs and publish and "figures" in ran:
        docs = pipe.root / "docs" / "figures"
        docs.mkdir(parents=True, exist_ok=True)
        for png in sorted((pipe.root / "paper_figs" / cfg.name).glob("*.png")):
            shutil.copyfile(png, docs / png.name)
        print(f"figures: PNGs copied to {docs.relative_to(pipe.root)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
