"""The three t-soft rules on the streams of the property tests: tau_i and the target's lag.

Runs `tests/streams.py` (an online leaf of 10,000 parameters, a t-soft and a soft target
following it) for each rule of `tsoft_jax.RULES` -- "paper" (eq. 8 without epsilon, the
sigma^2 warm start: the default), "alg1" (Alg. 1's initialisation, sigma^2 from 1e-8) and
"mdrl" (the MDRL code's epsilon in the ratio: tsoft_jax 0.3) -- on

  - a drifting random walk (Adam-like steps of 3e-4) at tau = 0.005 (SAC/TD3's), 5,000 updates;
  - heavy-tailed steps of ~3e-7 (the paper's actor-critic's scale) at tau = 0.5, 3,000 updates;

prints a table (the lag / soft's lag from update 100, max and median; mean tau_i / tau after
2 / tau updates; the 5-95% range of tau_i) and draws docs/tsoft_rules.png.

  python -m benchmarks.tsoft_rules [--out docs/tsoft_rules.png]
"""

from __future__ import annotations

import argparse
import datetime
import platform
from pathlib import Path

import jax
import numpy as np

import tsoft_jax
from tests.streams import Stream, follow  # the streams the property tests check

ROOT = Path(__file__).resolve().parent.parent

SCENARIOS = {
  "drift, tau = 0.005": (Stream(lr=3e-4, drift=0.3), 0.005, 5000),
  "heavy-tailed 3e-7, tau = 0.5": (Stream(lr=3e-7, drift=0.0, heavy=True), 0.5, 3000),
}
STYLE = {"paper": ("tab:red", "-"), "alg1": ("tab:purple", "--"), "mdrl": ("tab:gray", ":")}


def measure() -> dict:
  out = {}
  for name, (stream, tau, steps) in SCENARIOS.items():
    for rule, kwargs in tsoft_jax.RULES.items():
      trace = follow(stream, tau, 1.0, kwargs["eps"], kwargs["warm_start"], steps=steps)
      trace = jax.tree.map(np.asarray, trace)
      out[name, rule] = (tau, trace.rate["a"], trace.lag["a"] / trace.soft_lag["a"])
  return out


def summary(results: dict) -> list[str]:
  lines = [
    "| stream | rule | lag / soft's lag from update 100: max | median | mean tau_i / tau"
    " (after 2/tau) | tau_i 5-95% range |",
    "|---|---|---:|---:|---:|---:|",
  ]
  for (name, rule), (tau, rate, ratio) in results.items():
    low, high = np.quantile(rate[100:], [0.05, 0.95])
    lines.append(
      f"| {name} | {rule} | {ratio[99:].max():.2f} | {np.median(ratio[99:]):.2f}"
      f" | {rate[int(2 / tau) :].mean() / tau:.3f}"
      f" | {high - low:.3g} |"
    )
  return lines


def plot(results: dict, path: Path) -> None:
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, axes = plt.subplots(2, 2, figsize=(12, 7.5))
  for row, name in enumerate(SCENARIOS):
    for rule in tsoft_jax.RULES:
      tau, rate, ratio = results[name, rule]
      color, style = STYLE[rule]
      x = np.arange(1, len(rate) + 1)
      label = {"paper": "paper (default)", "alg1": "Alg. 1 literally", "mdrl": "MDRL code's eps"}
      if row == 0:
        axes[row, 0].plot(x, rate / tau, style, color=color, label=label[rule], lw=1.2)
        axes[row, 0].set_yscale("log")
        axes[row, 0].set_ylabel("tau_i / tau")
      else:
        window = slice(0, 300)
        axes[row, 0].plot(x[window], rate[window], style, color=color, label=label[rule], lw=1)
        axes[row, 0].set_ylabel("tau_i")
      axes[row, 1].plot(x, ratio, style, color=color, label=label[rule], lw=1.2)
    axes[row, 0].set_title(f"{name}: tau_i of the leaf" + (" (first 300)" if row else ""))
    axes[row, 1].set_title(f"{name}: lag / the soft target's lag")
    axes[row, 1].set_ylabel("mean|theta - phi| / soft's")
    if row:  # rejected heavy-tailed steps: spikes over two decades
      axes[row, 1].set_yscale("log")
    axes[row, 1].axhline(1.0, color="k", lw=0.8, ls=":")
    for ax in axes[row]:
      ax.set_xlabel("update")
      ax.legend(fontsize=8)
  fig.suptitle("t-soft's rules on a 10,000-parameter leaf (nu = 1; soft target alongside)")
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", type=Path, default=ROOT / "docs" / "tsoft_rules.png")
  args = parser.parse_args()
  results = measure()
  print(f"{datetime.date.today()} · {platform.processor() or platform.machine()} · "
        f"jax {jax.__version__} · tsoft_jax {tsoft_jax.__version__}")  # fmt: skip
  print("\n".join(summary(results)))
  plot(results, args.out)
  print(f"figure: {args.out}")


if __name__ == "__main__":
  main()
