"""A study's final policies, deterministic against stochastic, from its checkpoint.

python -m experiments policies DIR [--episodes N] [--out DIR/policies.md]

The paper's test score is the median return of an agent's deterministic policy (the location
mu of eta), while its learning curve is the return of the stochastic policy it acts with. The
two can disagree: a policy can rely on its noise. Per agent, this runs both policies of the
final networks from the same starts (the test protocol's: with N equal to the study's
`test_episodes`, the deterministic episodes are scores.csv's; in a chaotic task such as
HalfCheetah this program's rounding, not the study's, moves their returns a little) and gives
the medians and ranges of their returns, with what the policy output along the deterministic
episodes: mean |mu|, the share of mu's entries beyond the action bounds (clipped), mean sigma,
mean nu_pi.
Needs the study's checkpoint (not kept in the repository's results).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

from experiments import study
from experiments.config import CHECKPOINT_FILE, POLICIES_FILE
from experiments.train import test_rollouts

# The stochastic episodes' action noise: its own stream, apart from the starts' and learning's.
NOISE_STREAM = 2_000_003


def policy_returns(out_dir: Path, episodes: int | None = None) -> list[dict]:
  """Per agent of the study in `out_dir`: its method, seed, the returns of its deterministic
  and stochastic policies (`episodes` each, default the study's `test_episodes`) and the
  deterministic episodes' `PolicyOutputs` (means over the episodes)."""
  config, trainer, carry, (seeds, _specs) = study.load_final_agents(out_dir)
  n = config.test_episodes if episodes is None else episodes

  @jax.jit
  def both(params, seed):
    noise = jax.random.fold_in(jax.random.PRNGKey(seed), NOISE_STREAM)
    deterministic, outputs = test_rollouts(trainer.env, trainer.networks, n, params, seed)
    stochastic, _ = test_rollouts(trainer.env, trainer.networks, n, params, seed, noise)
    return deterministic, stochastic, jax.tree.map(lambda x: x.mean(), outputs)

  rows = []
  for i, (method, seed) in enumerate(config.grid):
    params = jax.tree.map(lambda x, i=i: x[i], carry.agent.params)
    deterministic, stochastic, outputs = jax.device_get(both(params, seeds[i]))
    rows.append(
      {
        "method": method,
        "seed": seed,
        "deterministic": np.asarray(deterministic),
        "stochastic": np.asarray(stochastic),
        **{name: float(v) for name, v in outputs._asdict().items()},
      }
    )
  return rows


def policy_table(out_dir: Path, episodes: int | None = None) -> str:
  """The Markdown report of the docstring for the study in `out_dir`."""
  rows = policy_returns(out_dir, episodes)
  n = len(rows[0]["deterministic"])
  spread = lambda r: f"{np.median(r):.1f} ({r.min():.1f}, {r.max():.1f})"
  lines = [
    f"# {out_dir.name}: the final policies, deterministic and stochastic",
    "",
    f"Returns over {n} episodes each from the test protocol's starts: median (min, max). The"
    " deterministic policy acts with mu (the test protocol's), the stochastic one samples from"
    " the policy as it does while learning. Along the deterministic episodes: mean |mu|, the"
    " share of mu's entries beyond the action bounds (|mu| > 1, clipped), mean sigma, mean"
    " nu_pi.",
    "",
    "| method | seed | deterministic | stochastic | mean abs(mu) | share abs(mu) > 1 |"
    " mean sigma | mean nu_pi |",
    "|---|---:|---:|---:|---:|---:|---:|---:|",
  ]
  for r in rows:
    lines.append(
      f"| {r['method']} | {r['seed']} | {spread(r['deterministic'])} |"
      f" {spread(r['stochastic'])} | {r['abs_loc']:.3g} | {r['loc_beyond_bounds']:.2f} |"
      f" {r['scale']:.3g} | {r['df']:.3g} |"
    )
  return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(prog="python -m experiments policies", description=__doc__)
  parser.add_argument("dir", type=Path)
  parser.add_argument(
    "--episodes", type=int, default=None, help="per policy and agent (default: test_episodes)"
  )
  parser.add_argument("--out", type=Path, default=None, help="default: DIR/policies.md")
  args = parser.parse_args(argv)
  if args.episodes is not None and args.episodes < 1:
    parser.error(f"--episodes must be a positive integer, got {args.episodes}")
  if not (args.dir / CHECKPOINT_FILE).exists():
    print(f"error: {args.dir} holds no checkpoint", file=sys.stderr)
    return 2
  out = args.out or args.dir / POLICIES_FILE
  out.write_text(policy_table(args.dir, args.episodes))
  print(out)
  return 0
