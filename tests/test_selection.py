"""The selection study's pieces: method names with overrides, per-network target objects
traced per agent, and the per-factor report with Holm's correction."""

import csv
import math

import chex
import jax
import numpy as np
import pytest

from experiments import agent as A
from experiments import selection
from experiments.config import (
  StudyConfig,
  TargetNetworks,
  TaskConfig,
  method_spec,
)
from tests.test_agent import setup


def test_method_names_with_overrides():
  spec = method_spec("soft[tau=0.1;object=value]")
  assert spec.update[:3] == (1, 0.1, math.inf)
  assert spec.targets == TargetNetworks(1.0, 0.0)
  assert method_spec("hard[n=5]").update[:3] == (5, 1.0, math.inf)
  assert method_spec("t-soft[nu=10]").update[:3] == (1, 0.5, 10.0)
  assert method_spec("t-soft") == (tuple(method_spec("t-soft").update), TargetNetworks())
  assert method_spec("soft[object=policy]").targets == TargetNetworks(0.0, 1.0)


@pytest.mark.parametrize(
  ("name", "message"),
  [
    ("soft[tau=2]", "tau='2'"),
    ("soft[tau=0]", "in (0, 1]"),
    ("hard[n=0]", "an integer >= 1"),
    ("hard[n=2.5]", "an integer >= 1"),
    ("t-soft[nu=-1]", "> 0"),
    ("soft[object=critic]", "one of all, value, policy"),
    ("soft[foo=1]", "valid: n, tau, nu, object, rule, eps, warm"),
    ("t-soft[warm=maybe]", "warm='maybe'"),
    ("softer", "valid: none, hard, soft, t-soft"),
    ("soft[tau=0.1", "bad method"),
  ],
)
def test_bad_method_names_say_what_is_wrong(name, message):
  with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("(", r"\(")):
    method_spec(name)


def test_agent_inputs_carry_the_conditions_per_agent():
  config = StudyConfig(
    task=TaskConfig(task="cartpole", episodes=1),
    methods=("soft[object=value]", "hard[n=5]", "t-soft[nu=10]"),
    seeds=2,
  )
  _, spec = config.agent_inputs()
  np.testing.assert_array_equal(spec.targets.value, [1, 1, 1, 1, 1, 1])
  np.testing.assert_array_equal(spec.targets.policy, [0, 0, 1, 1, 1, 1])
  np.testing.assert_array_equal(spec.method.period, [1, 1, 5, 5, 1, 1])
  np.testing.assert_array_equal(spec.method.nu, [np.inf, np.inf, np.inf, np.inf, 10, 10])


def test_a_network_without_a_target_uses_its_online_parameters():
  networks, spec, _config, state, tr, base = setup("soft")
  step = jax.jit(
    lambda s, t, b, targets: A.agent_step(networks, spec._replace(targets=targets), s, t, b)
  )
  both, _ = step(state, tr, base, TargetNetworks(1.0, 1.0))
  value_only, info = step(state, tr, base, TargetNetworks(1.0, 0.0))
  # The spec's default: both networks with a target, as concrete values.
  plain, _ = jax.jit(lambda s, t, b: A.agent_step(networks, spec, s, t, b))(state, tr, base)
  # Both networks with a target: the step as without the argument, to the bit.
  chex.assert_trees_all_equal(both.target, plain.target)
  chex.assert_trees_all_equal(value_only.params, plain.params)
  chex.assert_trees_all_equal(value_only.target["value"], plain.target["value"])
  chex.assert_trees_all_equal(value_only.target["policy"], value_only.params["policy"])
  assert not np.allclose(
    jax.tree.leaves(plain.target["policy"])[0], jax.tree.leaves(plain.params["policy"])[0]
  )
  assert np.isfinite(float(info.divergence))


def _fake_scores(path, better=None):
  """A scores.csv of the 17 conditions x 10 seeds; `better` scores highest."""
  rng = np.random.default_rng(0)
  with open(path / "scores.csv", "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["task", "method", "seed", "test_median", "test_returns"])
    for method in selection.selection_methods():
      for seed in range(10):
        score = rng.normal(100.0 if method == better else 50.0, 5.0)
        writer.writerow(["cartpole", method, seed, f"{score:.3f}", f"{score:.3f}"])


def test_selection_methods_are_17_distinct_conditions():
  names = selection.selection_methods()
  assert len(names) == len(set(names)) == 17
  specs = {method_spec(n) for n in names}
  assert len(specs) == 17  # no two names are the same condition
  for factor, choice in selection.PAPER_CHOICE.items():
    assert choice in dict(selection.FACTORS[factor])


def test_report_names_the_best_level_and_corrects_for_many_tests(tmp_path):
  _fake_scores(tmp_path, better="t-soft[nu=10]")
  path = selection.write_report(tmp_path)
  text = path.read_text()
  assert (tmp_path / selection.SELECTION_FIGURE).stat().st_size > 0
  assert "| nu | 10 | `t-soft[nu=10]` |" in text
  assert "**nu**: beaten: 10" in text
  # Raw scores beside the normalised ones, and the successes at the cart-pole's 190 (none:
  # the fake scores are about 50 and 100).
  row = next(x for x in text.splitlines() if x.startswith("| nu | 10 |")).split("|")
  assert 95.0 < float(row[5].split("±")[0]) < 105.0 and row[6].strip() == "0/10"
  # Every other factor: all levels alike (noise only), so no Holm-significant difference.
  for factor in ("object", "n", "tau"):
    line = next(x for x in text.splitlines() if x.startswith(f"- **{factor}**"))
    assert "beaten" not in line, line


def test_holm_adjustment():
  assert selection.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
  adjusted = selection.holm([0.2, math.nan])
  assert adjusted[0] == pytest.approx(0.2) and math.isnan(adjusted[1])


def test_report_refuses_a_study_without_the_conditions(tmp_path):
  with open(tmp_path / "scores.csv", "w") as f:
    f.write("task,method,seed,test_median,test_returns\ncartpole,soft,0,1.0,1.0\n")
  with pytest.raises(ValueError, match="lacks the selection study's methods"):
    selection.write_report(tmp_path)


def test_the_run_command_is_one_cartpole_study_of_the_17_conditions(tmp_path, monkeypatch):
  import experiments.__main__ as cli
  from experiments import study

  seen = {}
  monkeypatch.setattr(
    study, "run_study", lambda config, out, progress=True: seen.update(config=config, out=out)
  )
  monkeypatch.setattr(selection, "write_report", lambda out: "report")
  # Through the one command line, which hands the rest of the line to selection's parser.
  assert cli.main(["selection", "run", "--out", str(tmp_path), "--max-steps", "5000"]) == 0
  config = seen["config"]
  assert seen["out"] == tmp_path and config.task.task == "cartpole"
  assert config.methods == selection.selection_methods() and len(config.methods) == 17
  assert (config.task.max_steps, config.seeds) == (5000, 10)
  # The cart-pole's budget, not the study CLI's short default of 20 episodes.
  assert config.task.episode_budget == 150
  # The study CLI takes the variants, and names a bad one in one line.
  from experiments.__main__ import build_parser

  args = build_parser().parse_args(["run", "--methods", "soft[tau=0.2],hard[n=5]"])
  assert args.methods == ("soft[tau=0.2]", "hard[n=5]")
  with pytest.raises(SystemExit):
    build_parser().parse_args(["run", "--methods", "soft[tau=2]"])
