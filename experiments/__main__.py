"""Command line: run a study, plot it, report it, or reproduce the paper's whole study.

python -m experiments run --task swingup --methods none,hard,soft,t-soft --seeds 10 --out DIR
python -m experiments plot DIR
python -m experiments report DIR
python -m experiments reproduce --out DIR [--budget-scale 0.1] [--max-steps N]
python -m experiments merge PART PART ... --out DIR   (parts: disjoint seeds or methods)
python -m experiments audit DIR [DIR ...]   (the numbers the reports round or do not print)
python -m experiments claims DIR [DIR ...] [--out F]   (a verdict per claim, one study per task)
python -m experiments leaf-stats DIR        (per-leaf t-soft statistics, from a checkpoint)
python -m experiments policies DIR          (final policies, deterministic and stochastic)
python -m experiments selection run|report ...   (the appendix's CartPole selection study)
python -m experiments offpolicy run|report ...   (soft vs t-soft in rejax's SAC and TD3)

plot and report also take a folder of studies (reproduce's --out, one subfolder per study):
they draw the paper's Figs. 4-7 over the subfolders named after their task, and report
writes the combined summary.md of all subfolders.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# Before any import of jax: one XLA CPU device per core, and in-place loop buffers
# (experiments/xla_flags.py says why, with the measurements) -- for `python -m experiments`
# only, not for a process that imports this module (a test session keeps its one device).
from experiments.xla_flags import apply_cpu_flags, cpu_devices_from_argv

if __name__ == "__main__":
  apply_cpu_flags(cores=cpu_devices_from_argv(sys.argv))

import tsoft_jax
from experiments.config import config_from_dict, method_spec, parse_rule, split_methods

# The README's default study: sized to finish within 10 minutes on a 2-core CPU (5 min measured).
# Every other default is the config dataclasses' own (read from them below, not repeated).
DEFAULT_EPISODES = 20


def _int_parser(minimum: int, expected: str):
  def parse(text: str) -> int:
    try:
      value = int(text)
    except ValueError:
      raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
    if value < minimum:
      raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
    return value

  return parse


_positive_int = _int_parser(1, "a positive integer")
_non_negative_int = _int_parser(0, "an integer >= 0")


def _positive_float(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
  if not value > 0:
    raise argparse.ArgumentTypeError(f"expected a positive number, got {value}")
  return value


def _non_negative_float(text: str) -> float:
  try:
    value = float(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
  if not value >= 0:
    raise argparse.ArgumentTypeError(f"expected a number >= 0, got {value}")
  return value


def _methods(text: str) -> tuple[str, ...]:
  names = split_methods(text)
  for name in names:
    try:
      method_spec(name)
    except ValueError as error:
      raise argparse.ArgumentTypeError(str(error)) from None
  if not names:
    raise argparse.ArgumentTypeError("give at least one method")
  return names


def _rule(text: str) -> str:
  try:
    parse_rule(text)
  except ValueError as error:
    raise argparse.ArgumentTypeError(str(error)) from None
  return text.strip()


def _study_args(p: argparse.ArgumentParser) -> None:
  from experiments.config import (
    BACKENDS,
    POLICY_REGULARIZERS,
    AgentConfig,
    NetworkConfig,
    StudyConfig,
    TaskConfig,
  )

  study, task, network, agent = StudyConfig(), TaskConfig(), NetworkConfig(), AgentConfig()
  p.add_argument("--seeds", type=_positive_int, default=study.seeds, help="trials per method")
  p.add_argument("--first-seed", type=_non_negative_int, default=study.first_seed,
                 help="the first trial's seed (a part of a longer study; join the parts with"
                 " merge)")  # fmt: skip
  p.add_argument("--backend", choices=BACKENDS, default=None, help="default: the task's")
  p.add_argument("--episode-length", type=_positive_int, default=task.episode_length,
                 help="time limit in steps (default: the task's, 1000; cartpole 200)")  # fmt: skip
  p.add_argument("--hidden-layers", type=_positive_int, default=network.hidden_layers,
                 help="L (paper: 5)")  # fmt: skip
  p.add_argument("--hidden-units", type=_positive_int, default=network.hidden_units,
                 help="N (paper: 100)")  # fmt: skip
  p.add_argument("--chunk-steps", type=_positive_int, default=study.chunk_steps,
                 help="env steps per compiled chunk (a checkpoint after each)")  # fmt: skip
  p.add_argument("--max-steps", type=_positive_int, default=task.max_steps,
                 help="cap each agent's learning steps (it stops at its episodes or at this"
                 " many steps, whichever comes first; default: no cap)")  # fmt: skip
  p.add_argument("--test-episodes", type=_positive_int, default=study.test_episodes)
  p.add_argument("--policy-regularizer", choices=POLICY_REGULARIZERS,
                 default=agent.policy_regularizer)  # fmt: skip
  p.add_argument("--target-rule", type=_rule, default=study.target_rule,
                 help="t-soft's rule for the methods that do not name theirs: paper (eq. 8"
                 " without epsilon, sigma^2 warm start; the default), alg1 (Alg. 1's"
                 " initialisation), mdrl (the MDRL code's epsilon in the ratio, as the"
                 " 2026-12-14 studies), or parts: 'eps=1e-20,warm=0'. A method names its own"
                 " as t-soft[rule=mdrl]")  # fmt: skip
  p.add_argument("--target-eps", type=_non_negative_float, default=None,
                 help="t-soft's epsilon in the ratio of eq. 8 (default: the rule's; paper 0,"
                 " mdrl 1e-8)")  # fmt: skip
  p.add_argument("--quiet", action="store_true", help="no progress bar")
  from experiments import distributed

  distributed.add_arguments(p)


# Subcommands with command lines of their own: (module, help).
_DELEGATED = {
  "offpolicy": ("experiments.offpolicy", "soft vs t-soft in rejax's SAC and TD3: run, report"),
  "selection": ("experiments.selection", "the appendix's CartPole selection study: run, report"),
  "leaf-stats": ("experiments.leaf_stats", "a study's per-leaf t-soft statistics (checkpoint)"),
  "policies": ("experiments.policies", "a study's final policies, deterministic and stochastic"),
}


def build_parser() -> argparse.ArgumentParser:
  from experiments.config import PAPER_TASKS, TASKS, StudyConfig

  parser = argparse.ArgumentParser(
    prog="python -m experiments",
    description="The t-soft paper's online actor-critic on Brax: studies, figures, reports.",
  )
  sub = parser.add_subparsers(dest="command", required=True)
  for name, (_, text) in _DELEGATED.items():
    # Their own parsers read the rest of the line (`python -m experiments offpolicy --help`).
    delegated = sub.add_parser(name, help=text, add_help=False)
    delegated.add_argument("rest", nargs=argparse.REMAINDER)

  run = sub.add_parser("run", help="run (or resume) one study: methods x seeds on one task")
  run.add_argument("--task", choices=TASKS, default="swingup")
  run.add_argument("--methods", type=_methods, default=StudyConfig().methods,
                   help="comma-separated: " + ",".join(tsoft_jax.PRESETS)
                   + "; each may take overrides, e.g. soft[tau=0.1;object=value] (n, tau, nu, "
                   "object = all|value|policy)")  # fmt: skip
  run.add_argument("--episodes", type=_positive_int, default=DEFAULT_EPISODES,
                   help=f"learning episodes per agent (default {DEFAULT_EPISODES}; the paper:"
                   " 150 / 2000 / 1500 / 1500)")  # fmt: skip
  run.add_argument("--out", type=Path, default=None, help="output folder (default runs/TASK)")
  run.add_argument("--config", type=Path, default=None,
                   help="rerun a config.json's study (other study flags are ignored)")  # fmt: skip
  _study_args(run)

  plot = sub.add_parser(
    "plot", help="(re)draw a study's figures, or a folder of studies' Figs. 4-7"
  )
  plot.add_argument("dir", type=Path)
  report = sub.add_parser(
    "report", help="(re)write a study's summary.md, or a folder of studies' summary and figures"
  )
  report.add_argument("dir", type=Path)

  compare = sub.add_parser(
    "compare", help="folders of studies side by side (e.g. two rules): scores, tau_i, divergence"
  )
  compare.add_argument("dirs", type=Path, nargs="+", help="2 to 4 folders of studies")
  compare.add_argument("--labels", nargs="+", required=True, help="one per folder")
  compare.add_argument("--out", type=Path, required=True, help="the PNG to write")

  merge = sub.add_parser(
    "merge",
    help="join finished parts of one study (disjoint seeds, --first-seed, or disjoint"
    " methods, --methods) into one",
  )
  merge.add_argument("parts", type=Path, nargs="+", help="the parts' folders")
  merge.add_argument("--out", type=Path, required=True, help="the merged study's folder")

  audit = sub.add_parser(
    "audit",
    help="the numbers the docs quote that report rounds or does not print (Markdown on stdout)",
  )
  audit.add_argument("dirs", type=Path, nargs="+", help="studies or folders of studies")

  claims = sub.add_parser(
    "claims",
    help="a verdict per claim of the paper's section 4.4, one study per task (Markdown)",
  )
  claims.add_argument(
    "dirs", type=Path, nargs="+", help="one finished study per task, or folders of studies"
  )
  claims.add_argument("--out", type=Path, help="the Markdown file to write (default: stdout)")

  rep = sub.add_parser("reproduce", help="the paper's study: 4 tasks x 4 methods, task by task")
  rep.add_argument("--out", type=Path, default=Path("runs/reproduce"))
  rep.add_argument("--budget-scale", type=_positive_float, default=1.0,
                   help="scale the paper's episode budgets (e.g. 0.1)")  # fmt: skip
  rep.add_argument("--tasks", default=",".join(PAPER_TASKS))
  _study_args(rep)
  return parser


def _config(args, task: str, methods, episodes: int):
  from experiments.config import AgentConfig, NetworkConfig, StudyConfig, TaskConfig

  return StudyConfig(
    task=TaskConfig(task, args.backend, args.episode_length, episodes, args.max_steps),
    methods=tuple(methods),
    seeds=args.seeds,
    network=NetworkConfig(hidden_layers=args.hidden_layers, hidden_units=args.hidden_units),
    agent=AgentConfig(policy_regularizer=args.policy_regularizer),
    chunk_steps=args.chunk_steps,
    test_episodes=args.test_episodes,
    first_seed=args.first_seed,
    target_rule=_rule_of(args),
  )


def _rule_of(args) -> str:
  """`--target-rule`, with `--target-eps` as its last part (a study's default rule)."""
  from experiments.config import parse_rule, rule_text

  if args.target_eps is None:
    return args.target_rule
  rule = parse_rule(f"{args.target_rule};eps={args.target_eps!r}")
  return rule_text(rule["eps"], rule["warm_start"])


def _finish(out_dir: Path) -> None:
  from experiments.config import EPISODES_FILE, FIGURE_FILES, SCORES_FILE, SUMMARY_FILE

  print(f"results: {out_dir}/{SUMMARY_FILE}, {out_dir}/{EPISODES_FILE}, {out_dir}/{SCORES_FILE}")
  print(f"figures: {', '.join(str(out_dir / f) for f in FIGURE_FILES)}")


def main(argv: list[str] | None = None) -> int:
  from experiments.config import StudyConfig

  argv = sys.argv[1:] if argv is None else argv
  if argv and argv[0] in _DELEGATED:
    # Straight to the subcommand's own parser: argparse's REMAINDER would not take a leading
    # option such as `--help` (`python -m experiments offpolicy --help`).
    import importlib

    if argv[0] != "offpolicy":  # offpolicy silences what it needs itself, once it runs
      from experiments import noise

      noise.silence()
    return importlib.import_module(_DELEGATED[argv[0]][0]).main(argv[1:])
  args = build_parser().parse_args(argv)
  # plot and report read the CSVs only: they import no physics engine.
  from experiments import results

  if args.command == "merge":
    try:
      written = results.merge_studies(args.parts, args.out)
    except ValueError as error:
      print(f"error: {error}", file=sys.stderr)
      return 2
    for path in written:
      print(path)
    return 0
  if args.command == "audit":
    from experiments.results.audit import audit

    try:
      print(audit(args.dirs), end="")
    except ValueError as error:
      print(f"error: {error}", file=sys.stderr)
      return 2
    return 0
  if args.command == "claims":
    from experiments.results.claims import claims

    try:
      text = claims(args.dirs)
    except ValueError as error:
      print(f"error: {error}", file=sys.stderr)
      return 2
    if args.out is None:
      print(text, end="")
    else:
      args.out.write_text(text)
      print(args.out)
    return 0
  if args.command == "compare":
    try:
      print(results.write_comparison_figure(args.dirs, args.labels, args.out))
    except ValueError as error:
      print(f"error: {error}", file=sys.stderr)
      return 2
    return 0
  if args.command in ("plot", "report"):
    if (args.dir / "scores.csv").exists():
      if args.command == "plot":
        written = results.write_figures(args.dir)
      else:
        written = [results.write_report(args.dir)]
    elif args.dir.is_dir():
      # A folder of studies (reproduce's): Figs. 4-7, and with report the combined summary.
      try:
        studies = results.study_dirs(args.dir)
      except ValueError as error:  # a studies.txt that names no study
        print(f"error: {error}", file=sys.stderr)
        return 2
      if not studies:
        print(f"error: {args.dir} holds no finished study (no scores.csv)", file=sys.stderr)
        return 2
      written = results.write_collection_figures(args.dir) if results.task_dirs(args.dir) else []
      if args.command == "report":
        written.insert(0, results.write_collection_report(args.dir))
    else:
      print(f"error: {args.dir} holds no finished study (no scores.csv)", file=sys.stderr)
      return 2
    for path in written:
      print(path)
    return 0

  from experiments import compat, distributed, noise

  try:
    # Several processes: a supervised child, joined before JAX starts its backends; all but
    # process 0 print nothing but errors (the engine prints only in process 0).
    if (status := distributed.start(args, sys.argv[1:] if argv is None else argv)) is not None:
      return status
    noise.silence()  # the known third-party messages a user cannot act on (experiments/noise.py)
    # One line, not a traceback from deep inside Brax, when MuJoCo and Brax do not fit.
    compat.check_physics()
    from experiments import study

    if args.command == "run":
      if args.config is not None:
        config = config_from_dict(json.loads(args.config.read_text())["study"])
        out_dir = args.out or args.config.parent
      else:
        config = _config(args, args.task, args.methods, args.episodes)
        out_dir = args.out or Path("runs") / args.task
      outcome = study.run_study(config, out_dir, progress=not args.quiet)
      _finish(Path(outcome["out_dir"]))
      return 0

    from experiments.config import task_spec

    tasks = [task_spec(t.strip()).name for t in args.tasks.split(",") if t.strip()]
    methods = StudyConfig().methods
    for task in tasks:
      episodes = max(1, round(task_spec(task).episodes * args.budget_scale))
      print(f"== {task}: {len(methods)} methods x {args.seeds} seeds x {episodes} episodes")
      config = _config(args, task, methods, episodes)
      outcome = study.run_study(config, args.out / task, progress=not args.quiet)
      _finish(Path(outcome["out_dir"]))
    print(f"combined: {results.write_collection_report(args.out)}")
    for path in results.write_collection_figures(args.out):
      print(f"combined: {path}")
    return 0
  except (ValueError, compat.UnsupportedPhysicsError) as error:
    # ValueError: bad input or a folder holding another study (engine.StudyMismatchError).
    print(f"error: {error}", file=sys.stderr)
    return 2
  except KeyboardInterrupt:
    return 130


if __name__ == "__main__":
  sys.exit(main())
