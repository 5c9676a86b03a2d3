"""``safe-nav reproduce`` (the paper's experiments, cached) and ``safe-nav sweep`` (a grid of them).

Both run their stages on an executor: ``--executor local`` (default, this process) or ``--executor ray``
(independent stages as Ray tasks; ``--address`` an existing cluster). See :mod:`safe_nav.reproduction` and
:mod:`safe_nav.reproduction.sweep`.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from safe_nav.options import add_env_config, add_parser, add_progress, add_threads, progress_of
from safe_nav.reproduction.plan import ENV_IDS, EXECUTORS


def _add_executor(p: argparse.ArgumentParser) -> None:
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="who runs the stages: this process, or Ray tasks (needs the ray extra)")
    p.add_argument("--address", default=None,
                   help="with --executor ray: the cluster to join ('auto', or ray://HOST:10001); none: a "
                   "local Ray instance")


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = add_parser(
        subparsers,
        "reproduce",
        "reproduce the paper's experiments (cached), with figures and tables",
        description="Land: models on 300/600/1000 samples x policies after 100/300/600 episodes; aerial and "
        "Dubins: one model and policy. Verification, ground truth, figures, tables and summary.json in "
        "--out. "
        "Every stage is cached in the run folder with its code version; a rerun only redoes what changed.",
    )
    p.add_argument("--env", choices=(*ENV_IDS, "all"), default="all", help="which env")
    p.add_argument("--quick", action="store_true", help="small sizes for CI (about a minute per env)")
    add_env_config(p)
    p.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    add_threads(p)
    add_progress(p)
    _add_executor(p)
    p.set_defaults(func=cmd_reproduce)

    p = add_parser(
        subparsers,
        "sweep",
        "a sweep of verifications (envs x samples x seeds x checkpoints x bounds x grids), cached",
        description="Verifies every combination of a sweep file (YAML or JSON; see "
        "safe_nav.reproduction.sweep) and writes sweep_summary.csv / .md with every report's verdict, "
        "S_safe, ground truth, coverage and times.",
    )
    p.add_argument("--config", type=Path, required=True, metavar="SWEEP.yaml|json", help="the sweep file")
    p.add_argument("--out", type=Path, default=None, help="output folder (none: the file's 'out')")
    add_threads(p)
    add_progress(p)
    _add_executor(p)
    p.set_defaults(func=cmd_sweep)


def cmd_reproduce(args: argparse.Namespace) -> int:
    from safe_nav.reproduction import ReproduceConfig, reproduce, tables

    envs = ENV_IDS if args.env == "all" else (args.env,)
    config = ReproduceConfig.create(envs, quick=args.quick, out=args.out, progress=progress_of(args),
                                    threads=args.threads, executor=args.executor, address=args.address)
    if args.env_config_file:
        from safe_nav_envs.config import env_config, load_env_config

        if args.env == "all":
            raise ValueError("--env-config needs one --env (the env the configuration is for)")
        _, cfg = load_env_config(args.env_config_file, args.env)
        config = replace(config, plans=(replace(config.plans[0], env_config=env_config(args.env, cfg)),))
    result = reproduce(config)
    print()
    main = [c for c in result.controllers if not c.variant]
    print(tables.controllers_markdown([tables.controller_row(c) for c in main]))
    print(
        f"\n{len(result.stages)} stages, {sum(s.cached for s in result.stages)} cached, "
        f"{result.seconds:.1f} s; tables in {Path(args.out) / 'tables'}, summary {result.summary_path}"
    )
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from safe_nav.reproduction.sweep import SweepConfig, run_sweep

    config = SweepConfig.load(args.config)
    config = replace(config, out=args.out or config.out, threads=args.threads, progress=progress_of(args),
                     executor=args.executor, address=args.address)
    result = run_sweep(config)
    print(result.markdown)
    print(f"\n{len(result.rows)} verifications, {result.stages_cached} of {result.stages_total} stages "
          "cached, "
          f"{result.seconds:.1f} s; summary {result.csv_path} and {result.md_path}")
    return 0
