"""The ``asa`` command line.

::

    asa validate SPEC.yaml           check a spec; one ``file:LINE path: message`` line per problem
    asa check SPEC.yaml              check its components against their contracts (a table)
    asa schema                       JSON Schema of the spec (every registered strategy)
    asa plugins                      every registered strategy and where it comes from
    asa detect TRAJECTORIES.jsonl    ASA's missing-skill detection on an offline log
    asa run SPEC.yaml                train with ASA (see asa_plugin.run.loop)
    asa experiment EXPERIMENT.yaml   conditions x seeds (see asa_plugin.experiment.grid)
    asa compare DIR COND OVER        a paired gain read from an experiment's summary.json
    asa convert-checkpoint --trust DIR   rewrite a run's pickled checkpoints (earlier versions)

Exit status: 0 on success, 2 on any user error, 1 when the machine refused (disk full, read-only
file system, no rights, out of memory) or a check of ``asa check`` failed; either way stderr or
the table says what and where.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from asa_plugin import __version__
from asa_plugin.errors import AsaError


class CliError(AsaError):
    """A user error: printed on stderr, exit status 2."""


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exceptions whose message is meant for the user (everything else is a bug: traceback)."""
    return (AsaError, FileNotFoundError)


# ---- commands ------------------------------------------------------------------------------


def cmd_validate(args: argparse.Namespace) -> int:
    """A run spec (validated, its components built) or an experiment file (its conditions'
    specs validated and built with their overrides), told apart by their content.

    A run spec is validated against the spec models first, which need only the strategies'
    parameter models (pydantic): a spec with a wrong field fails here, before the runner, numpy
    or the components' modules (torch, SB3, MuJoCo) are imported. Only a valid spec is then
    built, which imports what its components need, to report what building finds (e.g.
    ``steps_per_iteration`` below the adapter's ``num_envs``, an unknown reference skill).
    """
    from pathlib import Path

    from asa_plugin.experiment.grid import check_experiment, is_experiment_file

    if is_experiment_file(Path(args.spec)):
        exp = check_experiment(Path(args.spec))
        print(f"{args.spec}: ok (experiment, {len(exp.conditions)} conditions)")
        return 0
    from asa_plugin.spec.models import load_spec

    load_spec(args.spec)  # SpecError: every field problem, nothing heavy imported yet
    from asa_plugin.run.prepare import check_run_spec

    check_run_spec(args.spec)
    print(f"{args.spec}: ok")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """Every checker that applies to the spec's components, built with tiny budgets: a table
    of passed / failed / not applicable; exit 1 when a check failed."""
    from asa_plugin.spec.models import load_spec

    load_spec(args.spec)  # SpecError: every field problem, nothing heavy imported yet
    from asa_plugin.checks.command import FAILED, check_components, format_rows

    rows, notes = check_components(args.spec, seed=args.seed)
    print(format_rows(rows, notes))
    return 1 if any(row.status == FAILED for row in rows) else 0


def cmd_schema(args: argparse.Namespace) -> int:
    from asa_plugin.spec.models import spec_json_schema

    print(json.dumps(spec_json_schema(), indent=2))
    return 0


def plugins_table() -> str:
    """The text ``asa plugins`` prints: one row per strategy, then what is unavailable."""
    from asa_plugin.plugins.registry import get_registry

    registry = get_registry()
    header = ("ROLE", "NAME", "DISTRIBUTION", "DESCRIPTION")
    rows = [(r.role, r.name, r.source, r.description) for r in registry.registrations()]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(3)]
    lines = [
        "  ".join(cell.ljust(w) for cell, w in zip(row[:3], widths)) + "  " + row[3]
        for row in [header, *rows]
    ]
    lines = [line.rstrip() for line in lines]
    for u in registry.unavailable:
        lines.append(f"unavailable: {u.role} {u.what} (plugin {u.plugin}): {u.reason}")
    return "\n".join(lines)


def cmd_plugins(args: argparse.Namespace) -> int:
    print(plugins_table())
    return 0


def cmd_detect(args: argparse.Namespace) -> int:
    from asa_plugin.detection.candidates import detect_file
    from asa_plugin.detection.trajectory_files import sample_trajectories_path
    from asa_plugin.detection.trie import check_detect_options

    if args.sample and args.trajectories is not None:
        raise CliError(f"give TRAJECTORIES.jsonl or --sample, not both (got {args.trajectories} "
                       "and --sample)")
    if not args.sample and args.trajectories is None:
        raise CliError("asa detect needs TRAJECTORIES.jsonl, or --sample to run on the bundled "
                       f"sample trajectories ({sample_trajectories_path()})")
    options = {
        "min_length": args.min_length,
        "max_length": args.max_length,
        "min_count": args.min_count,
        "min_f_score": args.min_f_score,
        "null_model": args.null_model,
        "top_k": args.top,
    }
    options = {k: v for k, v in options.items() if v is not None}
    path = sample_trajectories_path() if args.sample else args.trajectories
    out_of_memory = False
    try:  # the flags first, named as typed, before a large file is read
        check_detect_options(**options, n_skills=args.n_skills, as_flags=True)
        result = detect_file(path, n_skills=args.n_skills, **options)
    except ValueError as exc:  # TrajectoryFileError is a ValueError too
        raise CliError(str(exc)) from exc
    except MemoryError:  # reported below, once the frames holding the file's data are gone
        out_of_memory = True
    if out_of_memory:
        from asa_plugin.storage.files import OutOfMemoryError

        raise OutOfMemoryError(f"{path}: out of memory reading the trajectories and detecting "
                               "in them; asa detect holds the numbers of every trajectory in "
                               "memory: run it with more memory, or on a part of the file "
                               "(whole lines)")
    print(json.dumps(result, indent=2) if args.json else candidates_table(result))
    return 0


def candidates_table(candidates: list[dict]) -> str:
    """What ``asa detect`` prints without ``--json``: one line per candidate, best first."""
    if not candidates:
        return ("no candidate: no skill sequence occurs at least --min-count times with an "
                "f-score of at least --min-f-score (lower them to see weaker ones)")
    rows = [(str(i), f"{c['f_score']:.2f}", str(c["count"]), f"{c['null_count']:.4g}",
             " ".join(str(s) for s in c["skills"])) for i, c in enumerate(candidates, 1)]
    header = ("rank", "f-score", "count", "null count", "skills")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(4)]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(row[:4], widths)) + "  " + row[4]
             for row in [header, *rows]]
    return "\n".join(lines + [(f"{len(candidates)} candidate(s), best first (f-score = count / "
                              "null count; --json for the full output)")])


def cmd_run(args: argparse.Namespace) -> int:
    if args.spec is None and args.resume is None:
        raise CliError("asa run needs SPEC.yaml, or --resume DIR to continue a run")
    from pathlib import Path

    from asa_plugin.experiment.grid import is_experiment_file
    from asa_plugin.run.prepare import prepare_run

    if args.spec is not None and is_experiment_file(Path(args.spec)):
        raise CliError(f"{args.spec} is an experiment file; run it with `asa experiment "
                       f"{args.spec}` (asa run takes a run spec)")
    run = prepare_run(args.spec, seed=args.seed, out=args.out, budget=args.budget,
                      resume=args.resume, show_progress=not args.quiet)
    out_dir = run.run(resume=bool(args.resume))
    timings = Path(out_dir) / "timings.json"
    if args.quiet and timings.exists():  # without --quiet the runner prints it (stderr)
        from asa_plugin.run.summary import format_timings

        report = format_timings(json.loads(timings.read_text()))
        print("where the time went:\n" + report, file=sys.stderr, flush=True)
    from asa_plugin.run.summary import summarize_run

    print(summarize_run(out_dir))
    print(f"run written to {out_dir}")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from pathlib import Path

    from asa_plugin.experiment.command import run_experiment
    from asa_plugin.experiment.grid import is_run_spec_file

    path = Path(args.experiment)
    if is_run_spec_file(path):
        raise CliError(f"{path} is a run spec, not an experiment file; run it with `asa run "
                       f"{path}` (an experiment file names conditions and seeds)")
    summary = run_experiment(Path(args.experiment), workers=args.workers,
                             aggregate_only=args.aggregate_only, out=args.out,
                             backend=args.backend, address=args.address)
    print(json.dumps({k: v for k, v in summary.items() if k != "statuses"}, indent=2))
    failed = [s for s in summary.get("statuses", []) if str(s[2]).startswith("failed")]
    for s in failed:
        print(f"[experiment] {s[0]} seed {s[1]} {s[2]}")
    return 1 if failed else 0


def cmd_compare(args: argparse.Namespace) -> int:
    from asa_plugin.experiment.compare import compare, format_comparison

    gain = compare(args.dir, args.condition, args.over, metrics=args.metric, seeds=args.seeds)
    print(json.dumps(gain, indent=2) if args.json else format_comparison(gain))
    return 0


def _seed_list(text: str) -> list[int]:
    """``0-7`` or ``0,2,5`` or ``0-3,8``: the seeds, in that order."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: you must write seeds as 0-7, 0,2,5 or 0-3,8") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: give each seed once, e.g. 0-7")
    return seeds


def cmd_convert_checkpoint(args: argparse.Namespace) -> int:
    from asa_plugin.run.convert import convert_checkpoints

    converted = convert_checkpoints(args.dir, trust=args.trust,
                                    log=lambda line: print(line, file=sys.stderr, flush=True))
    if converted:
        print(f"{args.dir}: {len(converted)} checkpoint(s) converted; continue the run with "
              f"`asa run --resume {args.dir}`")
    return 0


# ---- parser --------------------------------------------------------------------------------


def _key_value(text: str) -> str:
    key, sep, value = text.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise argparse.ArgumentTypeError(
            f"{text!r}: you must write KEY=VALUE, e.g. iterations=20 or steps_per_iteration=500"
        )
    return text


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argparse parser of ``asa``."""
    parser = argparse.ArgumentParser(
        prog="asa", description="Adaptive Skill Acquisition for hierarchical RL agents."
    )
    parser.add_argument("--version", action="version", version=f"asa-plugin {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("validate", help="check a YAML spec")
    p.add_argument("spec", metavar="SPEC.yaml")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("check", help="check a spec's components against their contracts "
                       "(tiny budgets): a table of passed / failed / not applicable")
    p.add_argument("spec", metavar="SPEC.yaml")
    p.add_argument("--seed", type=int, help="override the spec's seed")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("schema", help="print the JSON Schema of specs")
    p.set_defaults(func=cmd_schema)

    p = sub.add_parser("plugins", help="list every registered strategy")
    p.set_defaults(func=cmd_plugins)

    p = sub.add_parser("detect", help="detect missing skills in a JSON-lines trajectory log")
    p.add_argument("trajectories", metavar="TRAJECTORIES.jsonl", nargs="?",
                   help='one trajectory per line: {"skills": [int, ...], "observations": '
                   "[[float, ...], ...]} with one more observation than skills")
    p.add_argument("--sample", action="store_true",
                   help="run on the bundled sample trajectories (10 skills, planted sequence "
                   "2 2 5 8 8) instead of a file")
    p.add_argument("--min-length", type=int, help="shortest sequence counted (default 2)")
    p.add_argument("--max-length", type=int,
                   help="longest sequence counted (default 5, at most 20: time grows with its "
                   "square)")
    p.add_argument("--min-count", type=int, help="minimal count C, >= 1 (default 10)")
    p.add_argument("--min-f-score", type=float,
                   help="minimal f-score C/C_H, finite and >= 0 (default 2.0)")
    p.add_argument("--top", type=_positive_int, help="print only the best K candidates")
    p.add_argument("--null-model", choices=["empirical", "uniform"],
                   help="skill probabilities of the null policy (default empirical)")
    p.add_argument("--n-skills", type=_positive_int,
                   help="size of the skill set, at most 100000 (default: largest skill index "
                   "+ 1); every skill index of the file must be below it")
    p.add_argument("--json", action="store_true",
                   help="print the candidates as JSON (skills, count, null_count, f_score) "
                   "instead of a table")
    p.set_defaults(func=cmd_detect)

    p = sub.add_parser("run", help="train an HRL agent with ASA")
    p.add_argument("spec", metavar="SPEC.yaml", nargs="?")
    p.add_argument("--seed", type=int, help="override the spec's seed")
    p.add_argument("--out", metavar="DIR", help="run directory (default: the spec's output_dir)")
    p.add_argument("--set", "--budget", dest="budget", metavar="K=V", nargs="+",
                   action="extend", type=_key_value,
                   help="override spec entries, e.g. --set iterations=20 adapter.num_envs=8 "
                   "(iterations / steps_per_iteration address budget; --budget is an alias)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar or log lines (the time report and summary stay)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("experiment", help="run conditions x seeds of an experiment")
    p.add_argument("experiment", metavar="EXPERIMENT.yaml")
    p.add_argument("--workers", type=_positive_int,
                   help="parallel runs (default: the file's; on Ray: as many as the cluster's "
                   "CPUs hold)")
    p.add_argument("--backend", choices=["local", "ray"],
                   help="local: worker processes on this machine; ray: one Ray task per run "
                   "(pip install \"asa-plugin[ray]\"; docs/ray.md) (default: the file's "
                   "backend, else local)")
    p.add_argument("--address", metavar="ADDR",
                   help="with --backend ray: the Ray cluster to join, e.g. HEAD:6379 (default: "
                   "RAY_ADDRESS, else a new local Ray instance)")
    p.add_argument("--out", metavar="DIR", help="output directory (default: the file's "
                   "output_dir, else runs/experiments/NAME); e.g. --out results/NAME")
    p.add_argument("--aggregate-only", action="store_true",
                   help="start no run; aggregate the finished runs (plots, summary) only")
    p.set_defaults(func=cmd_experiment)

    p = sub.add_parser(
        "compare", help="the paired gain of one condition over another in an aggregated "
        "experiment folder (exploratory: one its file does not declare)")
    p.add_argument("dir", metavar="DIR", help="the folder `asa experiment --out DIR` wrote "
                   "(its summary.json)")
    p.add_argument("condition", metavar="CONDITION")
    p.add_argument("over", metavar="OVER")
    p.add_argument("--metric", action="append", metavar="METRIC",
                   help="a metric to compare (repeatable; default: every metric both have)")
    p.add_argument("--seeds", type=_seed_list, metavar="SEEDS",
                   help="e.g. 0-7: these seeds, each finished by both (default: every seed both "
                   "finished)")
    p.add_argument("--json", action="store_true", help="print the gain as JSON")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser(
        "convert-checkpoint",
        help="rewrite the pickled checkpoints of a run (written by earlier versions) in the "
        "format that cannot run code; loading them runs their code, so only with --trust")
    p.add_argument("dir", metavar="DIR", help="the run directory (holding spec.yaml and "
                   "checkpoint/)")
    p.add_argument("--trust", action="store_true",
                   help="you trust DIR: its pickles are loaded once, running any code they hold")
    p.set_defaults(func=cmd_convert_checkpoint)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``asa`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("asa: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `asa plugins | head`: the reader left; not an error of ours
        _silence_stdout()
        return 0
    except Exception as exc:
        from asa_plugin.storage.files import is_resource_fault, resource_fault_message

        if is_resource_fault(exc):  # disk full, read-only, no rights, out of memory
            print(f"asa {args.command}: error: {resource_fault_message(exc)}", file=sys.stderr)
            return 1
        if not isinstance(exc, _user_errors()):
            raise
        _print_error(args.command, exc)
        return 2


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush raises no second error."""
    import contextlib
    import os

    # stdout without a file descriptor (any exception): nothing to flush, nothing to silence
    with contextlib.suppress(Exception):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _print_error(command: str, exc: Any) -> None:
    problems = exc.problems if isinstance(exc, AsaError) else []
    if problems:
        for line in problems:
            print(line, file=sys.stderr)
        return
    message = str(exc) or type(exc).__name__
    if isinstance(exc, FileNotFoundError) and exc.filename:
        message = f"{exc.filename}: no such file or directory"
    print(f"asa {command}: error: {message}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
