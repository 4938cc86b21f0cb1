"""Running studies for real: resume, Ctrl-C, the CLI end to end, bad input."""

import contextlib
import errno
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import tsoft_jax
from experiments import __main__ as cli
from experiments import config as config_lib
from experiments import engine, results, study

TINY = [
    "--task", "cartpole", "--backend", "analytic", "--methods", "none,t-soft", "--seeds", "2",
    "--episodes", "2", "--episode-length", "10", "--hidden-layers", "1", "--hidden-units", "8",
    "--chunk-steps", "7", "--test-episodes", "2", "--quiet",
]  # fmt: skip


def _git_source():
  root = Path(__file__).resolve().parent.parent
  git = lambda *a: subprocess.run(["git", *a], cwd=root, capture_output=True, text=True)
  head = git("rev-parse", "HEAD")
  if head.returncode != 0:
    return {"git_commit": None, "git_dirty": None}
  return {
    "git_commit": head.stdout.strip(),
    "git_dirty": bool(git("status", "--porcelain").stdout.strip()),
  }


def _parsed(argv):
  args = cli.build_parser().parse_args(["run", *argv])
  return args, args.task, args.methods, args.episodes


def tiny_config():
  return cli._config(*_parsed(TINY))


def read(path):
  return path.read_bytes()


def test_cli_runs_a_tiny_study_end_to_end(tmp_path, capsys):
  out = tmp_path / "study"
  assert cli.main(["run", *TINY, "--out", str(out)]) == 0
  printed = capsys.readouterr().out
  assert f"{out}/summary.md" in printed and "learning_curves.png" in printed
  for name in ("config.json", "episodes.csv", "scores.csv", "summary.md", "checkpoint.msgpack"):
    assert (out / name).exists(), name
  for name in ("learning_curves.png", "scores.png", "tau.png", "divergence.png"):
    data = (out / name).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name
  config = json.loads((out / "config.json").read_text())
  assert config["study"]["methods"] == ["none", "t-soft"]
  assert config["versions"]["jax"] and len(config["agents"]) == 4
  # Provenance: the commit and tree state of this checkout, tsoft_jax's version from its code.
  assert config["source"] == _git_source()
  assert config["versions"]["tsoft_jax"] == tsoft_jax.__version__
  episodes = (out / "episodes.csv").read_text().splitlines()
  assert episodes[0].startswith("task,method,seed,episode,return,length,value_rate_mean")
  assert len(episodes) == 1 + 4 * 2
  scores = (out / "scores.csv").read_text().splitlines()
  assert len(scores) == 1 + 4 and len(scores[1].split(",")[-1].split(";")) == 2
  summary = (out / "summary.md").read_text()
  # Each method's row: its seeds, the mean test score and 95% CI from scores.csv.
  for method in ("none", "t-soft"):
    values = [float(r["test_median"]) for r in results.read_csv(out / "scores.csv")
              if r["method"] == method]  # fmt: skip
    mean, half = results.mean_ci(values)
    assert f"| {method} | 2 | {mean:.2f} | ±{half:.2f} |" in summary, method
  commit, dirty = config["source"]["git_commit"], config["source"]["git_dirty"]
  changes = "with uncommitted changes" if dirty else "no uncommitted changes"
  # ... and the machine and the start that config.json recorded.
  machine = config["machine"]
  code = (
    f"Code: commit {commit} ({changes}), tsoft_jax {tsoft_jax.__version__}, on {machine['cpu']}"
  )
  assert code in summary and f"started {config['started']}." in summary
  # plot and report redraw from the CSVs; rerunning a finished study changes nothing.
  before = read(out / "scores.csv")
  assert cli.main(["plot", str(out)]) == 0 and cli.main(["report", str(out)]) == 0
  assert cli.main(["run", *TINY, "--out", str(out)]) == 0
  assert read(out / "scores.csv") == before
  # A folder written before the step cap existed (no max_steps in its config.json) is the
  # same study: the same command takes it as finished.
  config = json.loads((out / "config.json").read_text())
  del config["study"]["task"]["max_steps"]
  (out / "config.json").write_text(json.dumps(config))
  assert cli.main(["run", *TINY, "--out", str(out)]) == 0
  assert read(out / "scores.csv") == before
  # The config.json reruns the same study.
  again = tmp_path / "again"
  assert (
    cli.main(["run", "--config", str(out / "config.json"), "--out", str(again), "--quiet"]) == 0
  )
  assert read(again / "episodes.csv") == read(out / "episodes.csv")


def test_resume_equals_uninterrupted(tmp_path):
  config = tiny_config()
  whole = study.run_study(config, tmp_path / "whole", progress=False)
  assert whole["finished"]
  part = study.run_study(config, tmp_path / "resumed", max_chunks=1, progress=False)
  assert not part["finished"] and (tmp_path / "resumed" / "checkpoint.msgpack").exists()
  assert not (tmp_path / "resumed" / "scores.csv").exists()
  # As if the first chunks ran on other code: the resumed config.json keeps that provenance.
  path = tmp_path / "resumed" / "config.json"
  written = json.loads(path.read_text())
  written["source"] = {"git_commit": "0" * 40, "git_dirty": True}
  path.write_text(json.dumps(written))
  done = study.run_study(config, tmp_path / "resumed", progress=False)
  assert done["finished"]
  for name in ("episodes.csv", "scores.csv"):
    assert read(tmp_path / "resumed" / name) == read(tmp_path / "whole" / name), name
  np.testing.assert_array_equal(done["scores"], whole["scores"])
  resumed = json.loads(path.read_text())
  assert resumed["source"] == _git_source()
  # The earlier stretch's machine and start stay with it; this stretch records its own.
  assert resumed["earlier_runs"] == [
    {
      "source": {"git_commit": "0" * 40, "git_dirty": True},
      "versions": written["versions"],
      "machine": written["machine"],
      "started": written["started"],
    }
  ]
  assert resumed["machine"] == engine.machine_description() and resumed["machine"]["cpu"]
  assert resumed["started"] >= written["started"]
  assert json.loads((tmp_path / "whole" / "config.json").read_text())["earlier_runs"] == []


def test_a_step_cap_ends_every_agent_at_its_cap(tmp_path):
  # TINY's episodes of 10 steps, 2 of them budgeted, capped at 13 steps: one logged episode
  # each, the second cut by the cap (not logged), and the study is finished and tested. The
  # cap is traced (`AgentSpec.step_cap`): the program is TINY's, read from the session's
  # compilation cache (tests/conftest.py), not compiled again.
  out = tmp_path / "capped"
  argv = ["run", *TINY, "--out", str(out)]
  assert cli.main([*argv, "--max-steps", "13"]) == 0
  rows = results.read_csv(out / "episodes.csv")
  assert len(rows) == 4 * 1 and {r["length"] for r in rows} == {"10"}
  assert len(results.read_csv(out / "scores.csv")) == 4
  config = json.loads((out / "config.json").read_text())
  assert config["study"]["task"]["max_steps"] == 13
  # A folder written before the cap existed (no max_steps in its config.json) still matches.
  del config["study"]["task"]["max_steps"]
  (out / "config.json").write_text(json.dumps(config))
  assert cli.main([*argv, "--max-steps", "13"]) == 2  # another study: the cap differs
  # (An uncapped folder of that age resumes: test_cli_runs_a_tiny_study_end_to_end.)


def test_the_step_cap_is_traced_so_any_caps_share_one_program():
  config = tiny_config()
  seeds, specs = config.agent_inputs()
  np.testing.assert_array_equal(specs.step_cap, 20)  # TINY's budget: 2 episodes of 10 steps
  mixed = (seeds, specs._replace(step_cap=jnp.array([13, 20, 13, 20], jnp.int32)))
  family = study.actor_critic_family(config)
  program = engine.compile_family(family, mixed)
  assert engine.compile_family(family, (seeds, specs)) is program  # one program, any caps
  placed = engine.place_inputs(mixed, program.sharding)
  carry = program.init(placed)
  for _ in range(3):  # 21 steps: every agent at its cap
    carry = program.run_chunk(carry, placed)
  np.testing.assert_array_equal(np.asarray(carry.steps), [13, 20, 13, 20])


def test_ctrl_c_leaves_a_usable_checkpoint(tmp_path, monkeypatch):
  config = tiny_config()
  whole = study.run_study(config, tmp_path / "whole", progress=False)
  real_save = engine.save_checkpoint
  calls = []

  def interrupting_save(*args, **kwargs):
    real_save(*args, **kwargs)
    calls.append(1)
    if len(calls) == 2:
      raise KeyboardInterrupt

  monkeypatch.setattr(engine, "save_checkpoint", interrupting_save)
  with pytest.raises(KeyboardInterrupt):
    study.run_study(config, tmp_path / "killed", progress=False)
  monkeypatch.setattr(engine, "save_checkpoint", real_save)
  done = study.run_study(config, tmp_path / "killed", progress=False)
  assert done["finished"]
  np.testing.assert_array_equal(done["scores"], whole["scores"])
  assert read(tmp_path / "killed" / "episodes.csv") == read(tmp_path / "whole" / "episodes.csv")


def test_sigterm_stops_after_the_running_chunk_and_the_same_command_resumes(
  tmp_path, monkeypatch, capsys
):
  """SIGTERM (preemption) during a chunk: the chunk ends, its checkpoint is written, one
  line says so, and the run exits with 143; the same call resumes to the uninterrupted CSVs."""
  assert threading.current_thread() is threading.main_thread()  # else SIGTERM ends pytest
  config = tiny_config()  # 3 chunks
  whole = study.run_study(config, tmp_path / "whole", progress=False)
  default = signal.getsignal(signal.SIGTERM)
  real_save = engine.save_checkpoint

  def preempted_save(*args, **kwargs):  # the signal arrives while chunk 1 is being saved
    os.kill(os.getpid(), signal.SIGTERM)
    real_save(*args, **kwargs)

  monkeypatch.setattr(engine, "save_checkpoint", preempted_save)
  out = tmp_path / "preempted"
  capsys.readouterr()
  with pytest.raises(engine.Preempted) as stopped:
    study.run_study(config, out, progress=False)
  assert (stopped.value.code, stopped.value.chunks) == (143, 1)
  assert capsys.readouterr().err.strip().splitlines()[-1] == (
    f"stopped by SIGTERM: the checkpoint after chunk 1 is in {out}; run the same command"
    " again to resume"
  )
  assert signal.getsignal(signal.SIGTERM) == default and not (out / engine.LOCK_FILE).exists()
  monkeypatch.setattr(engine, "save_checkpoint", real_save)
  done = study.run_study(config, out, progress=False)
  np.testing.assert_array_equal(done["scores"], whole["scores"])
  for name in ("episodes.csv", "scores.csv"):
    assert read(out / name) == read(tmp_path / "whole" / name), name


def test_one_writer_per_folder_a_stale_lock_and_a_folder_that_cannot_be_made(
  tmp_path, monkeypatch, capsys
):
  from experiments import offpolicy

  out = tmp_path / "study"
  out.mkdir()
  lock = out / engine.LOCK_FILE
  host = socket.gethostname()
  # A live holder (this test's parent process), and a holder on another host: refused,
  # before anything compiles, naming the holder; the folder is untouched.
  for holder in ({"host": host, "pid": os.getppid()}, {"host": "elsewhere", "pid": 1}):
    lock.write_text(json.dumps({**holder, "started": "2026-12-21T10:00:00+00:00"}))
    assert cli.main(["run", *TINY, "--out", str(out)]) == 2
    line = capsys.readouterr().err.strip()
    assert line == (
      f"error: {out} is in use by PID {holder['pid']} on {holder['host']} since"
      f" 2026-12-21T10:00:00+00:00 (its lock: {lock}); wait for it to end, or use another"
      " --out folder; delete the lock only if that process is gone"
    )
    assert sorted(p.name for p in out.iterdir()) == [engine.LOCK_FILE]
  # Every family's run takes the same lock.
  with pytest.raises(engine.StudyInUseError, match="in use by PID 1 on elsewhere"):
    offpolicy.run(offpolicy.ReplayStudy("sac", "pendulum", steps=8, eval_every=4), out)
  # A holder gone from this host (a killed run): taken over with a line, released at the end.
  gone = subprocess.Popen([sys.executable, "-c", "pass"])
  gone.wait()
  lock.write_text(json.dumps({"host": host, "pid": gone.pid, "started": "2026-12-21T10:00:00"}))
  assert cli.main(["run", *TINY, "--out", str(out)]) == 0
  assert f"taking over the lock of {out}: its holder, PID {gone.pid}" in capsys.readouterr().err
  assert not lock.exists() and (out / "scores.csv").exists()
  # Another host's lock written by this SLURM job (requeued): taken over.
  monkeypatch.setenv("SLURM_JOB_ID", "4242")
  lock.write_text(json.dumps({"host": "elsewhere", "pid": 1, "slurm_job": "4242"}))
  assert cli.main(["run", *TINY, "--out", str(out)]) == 0
  assert "PID 1 (started None), ran in this SLURM job (4242)" in capsys.readouterr().err
  assert not lock.exists()
  # An output folder that cannot be created: one line, no traceback.
  assert cli.main(["run", *TINY, "--out", "/proc/tsoft_jax_study"]) == 2
  assert capsys.readouterr().err.strip() == (
    "error: cannot create the output folder /proc/tsoft_jax_study: No such file or directory"
  )


def test_a_corrupt_checkpoint_falls_back_to_the_previous_one_or_says_how_to_start_over(
  tmp_path, capsys
):
  config = tiny_config()  # 3 chunks
  whole = tmp_path / "whole"
  study.run_study(config, whole, progress=False)
  assert not (whole / engine.PREVIOUS_CHECKPOINT_FILE).exists()  # removed once finished
  out = tmp_path / "study"
  study.run_study(config, out, max_chunks=2, progress=False)
  latest, previous = out / engine.CHECKPOINT_FILE, out / engine.PREVIOUS_CHECKPOINT_FILE
  assert previous.exists()
  good_latest = latest.read_bytes()
  # The latest checkpoint's bytes damaged: one line naming it, the resume starts from the
  # previous one (chunk 1) and ends with the uninterrupted run's CSVs.
  damaged = bytearray(good_latest)
  damaged[len(damaged) // 2] ^= 0xFF
  latest.write_bytes(bytes(damaged))
  capsys.readouterr()
  assert cli.main(["run", *TINY, "--out", str(out)]) == 0
  assert (
    f"the checkpoint {latest} is unusable (its checksum does not match its contents);"
    f" resuming from the previous one, {previous} (chunk 1)"
  ) in capsys.readouterr().err
  for name in ("episodes.csv", "scores.csv"):
    assert read(out / name) == read(whole / name), name
  # Both unusable (truncated, then garbage): one line on how to start over, exit 2.
  again = tmp_path / "again"
  study.run_study(config, again, max_chunks=2, progress=False)
  (again / engine.CHECKPOINT_FILE).write_bytes(good_latest[:100])
  (again / engine.PREVIOUS_CHECKPOINT_FILE).write_bytes(b"not a checkpoint")
  assert cli.main(["run", *TINY, "--out", str(again)]) == 2
  line = capsys.readouterr().err.strip()
  assert line.startswith(f"error: the checkpoint {again / engine.CHECKPOINT_FILE} is unusable")
  assert line.endswith(
    f"to start the study over, delete {engine.CHECKPOINT_FILE} and"
    f" {engine.PREVIOUS_CHECKPOINT_FILE} in {again}, or use another --out folder"
  )
  # Each checkpoint records the code that wrote it.
  state = engine._read_checkpoint(out / engine.CHECKPOINT_FILE)
  assert state["written_by"]["tsoft_jax"] == tsoft_jax.__version__


def test_a_full_disk_keeps_the_previous_checkpoint_and_stops_in_one_line(
  tmp_path, monkeypatch, capsys
):
  """The second checkpoint's write fails for want of space: a real small filesystem (a
  1 MiB tmpfs, filled after the first checkpoint) where the machine lets this process mount
  one, else ENOSPC injected at the write's fsync. The first checkpoint stays, one line says
  so (exit 1 from the command line), and after space is freed the same command resumes."""
  config = tiny_config()
  whole = study.run_study(config, tmp_path / "whole", progress=False)
  disk = tmp_path / "disk"
  disk.mkdir()
  mounted = subprocess.run(
    ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True
  ).returncode == 0  # fmt: skip
  out = disk / "study"
  filler = disk / "filler"
  real_save, real_fsync = engine.save_checkpoint, os.fsync
  saves = []

  def fsync(fd):  # the injected fault: no space for the second checkpoint
    if len(saves) == 1 and os.readlink(f"/proc/self/fd/{fd}").endswith(".msgpack.tmp"):
      raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    real_fsync(fd)

  def save_then_fill(*args, **kwargs):
    real_save(*args, **kwargs)
    saves.append(1)
    if mounted and len(saves) == 1:  # the real fault: the disk fills up
      with open(filler, "wb") as f, contextlib.suppress(OSError):
        while True:
          f.write(b"\0" * 65536)
          f.flush()

  try:
    monkeypatch.setattr(engine, "save_checkpoint", save_then_fill)
    if not mounted:
      monkeypatch.setattr(engine.os, "fsync", fsync)
    capsys.readouterr()
    with pytest.raises(SystemExit) as stopped:  # uncaught: exit status 1, no traceback
      cli.main(["run", *TINY, "--out", str(out)])
    assert stopped.value.code == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
      f"error: could not write the checkpoint after chunk 2 to {out / engine.CHECKPOINT_FILE}"
      " (No space left on device); the checkpoint after chunk 1 is kept: free space (or fix"
      " the folder) and run the same command again to resume"
    )
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.msgpack", "config.json"]
    monkeypatch.undo()
    filler.unlink(missing_ok=True)
    assert cli.main(["run", *TINY, "--out", str(out)]) == 0
    assert read(out / "episodes.csv") == read(tmp_path / "whole" / "episodes.csv")
    np.testing.assert_array_equal(
      [float(r["test_median"]) for r in results.read_csv(out / "scores.csv")],
      [float(r["test_median"]) for r in results.read_csv(tmp_path / "whole" / "scores.csv")],
    )
    assert whole["finished"]
  finally:
    if mounted:
      subprocess.run(["umount", "-l", str(disk)], capture_output=True)


def test_a_different_study_in_the_folder_is_refused_untouched(tmp_path, capsys):
  out = tmp_path / "study"
  study.run_study(tiny_config(), out, max_chunks=1, progress=False)
  before = {p.name: read(p) for p in out.iterdir()}
  other = [a if a != "none,t-soft" else "soft,t-soft" for a in TINY]
  assert cli.main(["run", *other, "--out", str(out)]) == 2
  assert "different study" in capsys.readouterr().err
  assert {p.name: read(p) for p in out.iterdir()} == before


@pytest.mark.parametrize(
  "argv, message",
  [
    (["run", "--methods", "none,polyak"], "none, hard, soft, t-soft"),
    (["run", "--task", "hopper"], "invalid choice"),
    (["run", "--backend", "bullet"], "invalid choice"),
    (["run", "--seeds", "0"], "positive integer"),
    (["run", "--first-seed", "-1"], "integer >= 0"),
    (["run", "--max-steps", "0"], "positive integer"),
    (["run", "--episodes", "-3"], "positive integer"),
    (["reproduce", "--budget-scale", "0"], "positive number"),
  ],
)
def test_bad_arguments_exit_with_a_clear_error(argv, message, capsys):
  with pytest.raises(SystemExit) as exit_info:
    cli.main(argv)
  assert exit_info.value.code == 2
  assert message in capsys.readouterr().err


def test_a_backend_the_task_cannot_run_on_stops_before_the_folder_is_made(tmp_path, capsys):
  out = tmp_path / "never"
  for backend, message in (("analytic", "closed-form"), ("spring", "mjx and generalized")):
    argv = ["run", "--task", "swingup", "--backend", backend, "--out", str(out), "--quiet"]
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_cli_defaults_are_the_config_dataclasses_own(monkeypatch):
  from experiments import config as config_lib

  args = cli.build_parser().parse_args(["run"])
  built = cli._config(args, args.task, args.methods, args.episodes)
  default = config_lib.StudyConfig(
    task=config_lib.TaskConfig("swingup", episodes=cli.DEFAULT_EPISODES)
  )
  assert built == default
  # A changed dataclass default reaches the CLI (it is read, not repeated).
  changed = type("N", (), {"hidden_layers": 7, "hidden_units": 33})
  monkeypatch.setattr(config_lib, "NetworkConfig", changed)
  args = cli.build_parser().parse_args(["run"])
  assert (args.hidden_layers, args.hidden_units) == (7, 33)
  # --target-eps takes 0, as the config does; a negative value is refused.
  assert cli.build_parser().parse_args(["run", "--target-eps", "0"]).target_eps == 0.0
  with pytest.raises(SystemExit):
    cli.build_parser().parse_args(["run", "--target-eps", "-1"])


def test_a_study_run_in_parts_merges_into_the_whole_study(tmp_path, capsys):
  # Seeds 0-1 (the tiny study), 1-2 and 2-3: one compiled program for all three (the seeds
  # are traced), and each agent's rows depend on its seed alone, not on its batch-mates.
  whole, shifted, later = tmp_path / "seeds0-1", tmp_path / "seeds1-2", tmp_path / "seeds2-3"
  compiles = engine.compiled_program.cache_info().misses
  for first, out in ((0, whole), (1, shifted), (2, later)):
    assert cli.main(["run", *TINY, "--first-seed", str(first), "--out", str(out)]) == 0
  assert (
    engine.compiled_program.cache_info().misses - compiles <= 1
  )  # 0 if an earlier test compiled it
  rows = {out: results.read_csv(out / "episodes.csv") for out in (whole, shifted, later)}
  seed = lambda out, s: [r for r in rows[out] if r["seed"] == str(s)]
  assert seed(shifted, 1) == seed(whole, 1) and seed(shifted, 2) == seed(later, 2)
  assert seed(whole, 0) != seed(whole, 1)
  merged = tmp_path / "merged"
  assert cli.main(["merge", str(later), str(whole), "--out", str(merged)]) == 0
  # The whole study's agent order (method-major), the parts' values as written.
  config = json.loads((merged / "config.json").read_text())
  assert (config["study"]["first_seed"], config["study"]["seeds"]) == (0, 4)
  order = [(a["method"], a["seed"]) for a in config["agents"]]
  assert order == [(m, s) for m in ("none", "t-soft") for s in range(4)]
  scores = results.read_csv(merged / "scores.csv")
  assert [(r["method"], int(r["seed"])) for r in scores] == order
  by_agent = {(r["method"], r["seed"], r["episode"]): r for r in rows[whole] + rows[later]}
  assert results.read_csv(merged / "episodes.csv") == [
    by_agent[m, str(s), str(e)] for m, s in order for e in range(2)
  ]
  assert [p["seeds"] for p in config["parts"]] == ["seeds 0-1", "seeds 2-3"]
  assert config["parts"][0]["source"] == json.loads((whole / "config.json").read_text())["source"]
  summary = (merged / "summary.md").read_text()
  assert "Code, by part: seeds 0-1 commit " in summary and "; seeds 2-3 commit " in summary
  for name in ("learning_curves.png", "scores.png", "tau.png", "divergence.png"):
    assert (merged / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
  # Refused, each with its reason.
  refusals = [
    ([str(whole), str(shifted)], "overlap: both run seed 1"),
    ([str(whole), str(whole)], "overlap: both run seed 0"),
    ([str(whole), str(tmp_path / "none")], "not a finished study"),
    ([str(whole)], "at least two parts"),
    ([str(merged), str(whole)], "itself a merge"),
    ([str(whole), str(later), "--out", str(whole)], "one of the parts"),
  ]
  # A gap and another study: seeds 2-3 as if they were 3-4, or with other test episodes.
  for name, change, message in (
    ("gap", {"first_seed": 3}, "no part runs seed 2"),
    ("other", {"test_episodes": 3}, "another study than"),
  ):
    shutil.copytree(later, tmp_path / name)
    path = tmp_path / name / "config.json"
    edited = json.loads(path.read_text())
    edited["study"] |= change
    path.write_text(json.dumps(edited))
    refusals.append(([str(whole), str(tmp_path / name)], message))
  capsys.readouterr()
  for argv, message in refusals:
    if "--out" not in argv:
      argv = [*argv, "--out", str(tmp_path / "refused")]
    assert cli.main(["merge", *argv]) == 2, argv
    assert message in capsys.readouterr().err, argv
  assert not (tmp_path / "refused").exists()


def test_plot_and_report_need_a_finished_study(tmp_path, capsys):
  assert cli.main(["plot", str(tmp_path)]) == 2
  assert "no finished study" in capsys.readouterr().err


def test_reproduce_runs_task_by_task_into_one_folder(tmp_path):
  argv = [
      "reproduce", "--out", str(tmp_path), "--tasks", "swingup", "--budget-scale", str(2 / 150),
      "--seeds", "1", "--backend", "generalized", "--episode-length", "10", "--hidden-layers", "1",
      "--hidden-units", "8", "--chunk-steps", "7", "--test-episodes", "2", "--quiet",
  ]  # fmt: skip
  assert cli.main(argv) == 0
  scores = (tmp_path / "swingup" / "scores.csv").read_text().splitlines()
  assert [row.split(",")[1] for row in scores[1:]] == ["none", "hard", "soft", "t-soft"]
  config = json.loads((tmp_path / "swingup" / "config.json").read_text())
  assert config["study"]["task"]["episodes"] == 2
  assert "## swingup" in (tmp_path / "summary.md").read_text()
  for name in ("fig4_learning_curves.png", "fig5_scores.png", "fig6_tau.png"):
    assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG", name
  # Resumable: a second call finds every task finished and changes nothing.
  before = read(tmp_path / "swingup" / "episodes.csv")
  assert cli.main(argv) == 0
  assert read(tmp_path / "swingup" / "episodes.csv") == before


def test_checkpoints_of_mjx_states_round_trip(tmp_path):
  # MJX states are pytrees whose treedef repr holds object addresses; the checkpoint must
  # not depend on them, or a study could never be resumed from another process.
  import jax

  from experiments.train import make_train

  args = cli.build_parser().parse_args(["run", *TINY])
  args.backend = "mjx"
  config = cli._config(args, args.task, args.methods, args.episodes)
  trainer = make_train(config)
  seeds, methods = config.agent_inputs()
  # A carry of MJX's structure with distinct values in every leaf: compiling MJX's reset
  # for a real one would take ~30 s and test nothing more about the file.
  template = jax.eval_shape(trainer.init, seeds, methods)
  carry = jax.tree.map(
    lambda s: (np.arange(np.prod(s.shape, dtype=int)) % 7).astype(s.dtype).reshape(s.shape),
    template,
  )
  engine.save_checkpoint(tmp_path, carry, 3)
  fresh_template = jax.eval_shape(make_train(config).init, seeds, methods)
  restored, chunks = engine.load_checkpoint(tmp_path, fresh_template)
  assert chunks == 3
  for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(carry), strict=True):
    np.testing.assert_array_equal(a, b)
  other = jax.eval_shape(trainer.init, seeds[:2], jax.tree.map(lambda x: x[:2], methods))
  with pytest.raises(engine.StudyMismatchError):
    engine.load_checkpoint(tmp_path, other)
  # A file of tsoft_jax 0.4 (no checksum, no writer) still resumes.
  from flax import serialization

  leaves = {str(i): np.asarray(x) for i, x in enumerate(jax.tree.leaves(carry))}
  old = {"leaves": leaves, "paths": engine._leaf_paths(carry), "chunks": 2}
  (tmp_path / engine.CHECKPOINT_FILE).write_bytes(serialization.msgpack_serialize(old))
  restored, chunks = engine.load_checkpoint(tmp_path, fresh_template)
  assert chunks == 2
  np.testing.assert_array_equal(jax.tree.leaves(restored)[-1], jax.tree.leaves(carry)[-1])
  with pytest.raises(engine.StudyMismatchError) as refused:
    engine.load_checkpoint(tmp_path, other)
  assert str(refused.value).endswith(
    "(it names no version: tsoft_jax 0.4 or an early 0.5 wrote it;"
    f" this is {tsoft_jax.__version__})"
  )


def test_one_study_compares_two_rules_side_by_side_from_the_command_line(tmp_path):
  """t-soft[rule=paper] and t-soft[rule=mdrl;...] as two methods of one study: the labels
  carry through the CSVs and the summary, the paper-rule agents repeat the tiny study's
  t-soft agents (the study's default rule is the paper's), and the MDRL rule's differ.
  Both studies have 4 agents and differ only in traced values: one family, one program."""
  both = tmp_path / "both"
  methods = "t-soft[rule=paper],t-soft[rule=mdrl;nu=1,tau=0.5]"
  at = TINY.index("--methods")
  argv = [*TINY[: at + 1], methods, *TINY[at + 2 :]]
  assert study.actor_critic_family(tiny_config()) is study.actor_critic_family(
    cli._config(*_parsed(argv))
  )
  compiles = engine.compiled_program.cache_info().misses
  assert cli.main(["run", *argv, "--out", str(both)]) == 0
  study.run_study(tiny_config(), tmp_path / "tiny", progress=False)
  assert engine.compiled_program.cache_info().misses - compiles <= 1  # 0 if compiled before
  written = json.loads((both / "config.json").read_text())["study"]
  assert written["methods"] == ["t-soft[rule=paper]", "t-soft[rule=mdrl;nu=1,tau=0.5]"]
  assert written["target_rule"] == "paper"
  rows = results.read_csv(both / "episodes.csv")
  paper, mdrl = ([r for r in rows if r["method"] == m] for m in written["methods"])
  default = [r for r in results.read_csv(tmp_path / "tiny" / "episodes.csv")
             if r["method"] == "t-soft"]  # fmt: skip
  assert len(paper) == len(mdrl) == len(default) == 4
  strip = lambda rs: [{k: v for k, v in r.items() if k != "method"} for r in rs]
  assert strip(paper) == strip(default)
  assert strip(mdrl) != strip(paper)
  summary = (both / "summary.md").read_text()
  assert "| t-soft[rule=paper] | 2 |" in summary
  assert "| t-soft[rule=mdrl;nu=1,tau=0.5] | 2 |" in summary


def test_leaf_stats_reads_a_studys_checkpoint(tmp_path, capsys):
  from experiments import leaf_stats

  out = tmp_path / "study"
  assert cli.main(["run", *TINY, "--out", str(out)]) == 0
  assert leaf_stats.main([str(out)]) == 0
  text = (out / "leaf_stats.md").read_text()
  # The default rule, the paper's: no epsilon in the ratio, the sigma^2 warm start.
  assert "## t-soft (tau = 0.5, nu = 1, eps = 0, warm start: on)" in text
  assert "## none" not in text
  assert (
    "parameter finite: True; target-leaf updates skipped for a non-finite online leaf (all"
    " agents): 0; non-finite values in the CSVs: 0." in text.replace("\n", " ")
  )
  rows = [line for line in text.splitlines() if line.startswith("| `['value']['value']['kernel']`")]
  assert len(rows) == 1 and rows[0].split(" | ")[1] == "8"  # the 8 hidden units
  assert leaf_stats.main([str(tmp_path)]) == 2 and "no checkpoint" in capsys.readouterr().err
  # The one command line's subcommand is the same program.
  (out / "leaf_stats.md").unlink()
  assert cli.main(["leaf-stats", str(out)]) == 0 and (out / "leaf_stats.md").read_text() == text


def test_policies_reads_a_studys_checkpoint_and_repeats_its_test_returns(tmp_path, capsys):
  out = tmp_path / "study"
  assert cli.main(["run", *TINY, "--out", str(out)]) == 0
  assert cli.main(["policies", str(out)]) == 0
  text = (out / "policies.md").read_text()
  rows = [line.split(" | ") for line in text.splitlines() if line.startswith("| none |")]
  rows += [line.split(" | ") for line in text.splitlines() if line.startswith("| t-soft |")]
  assert len(rows) == 4 and "over 2 episodes each" in text  # TINY's test_episodes
  # The deterministic policy from the protocol's starts is the study's own test: its median
  # is scores.csv's, agent by agent.
  scores = {
    (r["method"], r["seed"]): float(r["test_median"]) for r in results.read_csv(out / "scores.csv")
  }
  for row in rows:
    method, seed = row[0].strip("| "), row[1]
    assert float(row[2].split(" (")[0]) == pytest.approx(scores[(method, seed)], abs=0.05)
    assert 2.0 <= float(row[7].strip(" |")) < 1e3  # nu_pi >= min_df
  assert cli.main(["policies", str(tmp_path)]) == 2 and "no checkpoint" in capsys.readouterr().err
  with pytest.raises(SystemExit):
    cli.main(["policies", str(out), "--episodes", "0"])


@pytest.mark.parametrize(
  ("module", "command"),
  [("offpolicy", "offpolicy"), ("selection", "selection"), ("leaf_stats", "leaf-stats")],
)
def test_the_old_entry_points_name_the_new_command(module, command):
  old = subprocess.run(
    [sys.executable, "-m", f"experiments.{module}", "run"], capture_output=True, text=True,
    cwd=Path(__file__).resolve().parent.parent,
  )  # fmt: skip
  assert old.returncode == 1 and old.stdout == ""
  assert old.stderr.strip().splitlines() == [
    f"python -m experiments.{module} is now: python -m experiments {command}"
    + (" DIR" if command == "leaf-stats" else " ...")
  ]


@pytest.mark.parametrize("command", ["offpolicy", "selection", "leaf-stats", "policies"])
def test_each_subcommand_with_a_parser_of_its_own_prints_its_help(command, capsys):
  with pytest.raises(SystemExit) as exit_info:
    cli.main([command, "--help"])
  assert exit_info.value.code == 0
  assert capsys.readouterr().out.startswith(f"usage: python -m experiments {command} ")


def test_every_committed_config_reads_as_the_rule_it_ran():
  """Folders of every version load: 2026-12-14's without a rule field (the MDRL rule of
  their day) or with only target_eps, 2026-12-16's with the agent's target_eps and
  target_warm_start (experiments 0.4), today's with the study's target_rule."""
  results_dir = Path(__file__).resolve().parent.parent / "results"
  expected = {"2026-12-14": "mdrl", "2026-12-16": "paper", "2026-12-19": "paper"}
  seen = 0
  for path in sorted(results_dir.glob("2026-12-1*/**/config.json")):
    written = json.loads(path.read_text()).get("study")
    if written is None:  # the off-policy runner's config.json, a format of its own
      continue
    config = config_lib.config_from_dict(written)
    day = path.relative_to(results_dir).parts[0]
    want = "eps=1e-20,warm=0" if "eps1e-20" in str(path) else expected[day]
    assert config.target_rule == want, path
    assert config_lib.config_from_dict(config_lib.config_to_dict(config)) == config, path
    seen += 1
  assert seen >= 15
  # What a study writes today reads back as itself.
  config = tiny_config()
  assert config_lib.config_to_dict(config)["target_rule"] == "paper"
  assert config_lib.config_from_dict(config_lib.config_to_dict(config)) == config


def test_progress_extrapolates_the_slowest_agent_not_the_mean():
  stream = io.StringIO()
  bar = engine.Progress(stream=stream)
  bar.start = time.perf_counter() - 100.0  # 100 s in
  # The mean share is at 90% but the slowest agent at 50%: the study needs another 100 s,
  # not the 11 s that the mean would say.
  bar.update(
    0.9, episodes=90, steps=9000, start_done=0.0, start_steps=0, slowest=0.5, start_slowest=0.0
  )
  line = stream.getvalue()
  assert "90%" in line and "remaining 0:01:40" in line and "90 agent-steps/s" in line
  # Without the slowest agent's share the mean's extrapolation is what it shows.
  bar.update(0.5, episodes=50, steps=5000, start_done=0.0, start_steps=0)
  assert "remaining 0:01:4" in stream.getvalue().splitlines()[-1]


def test_a_checkpoint_of_several_processes_is_refused_on_one(tmp_path, capsys):
  """A folder checkpointed by a study on several processes (`checkpoint.shards/<chunk>`)
  resumes only on several: one process refuses it in one line naming both topologies. A
  folder in the orbax format of early 0.5.0.dev0 checkouts is refused by name."""
  out = tmp_path / "study"
  study.run_study(tiny_config(), out, max_chunks=1, progress=False)
  (out / "checkpoint.msgpack").unlink()
  (out / "checkpoint.orbax" / "1").mkdir(parents=True)
  assert cli.main(["run", *TINY, "--out", str(out)]) == 2
  assert capsys.readouterr().err.strip() == (
    f"error: the checkpoint in {out} is in orbax's format (checkpoint.orbax), which only early"
    " tsoft_jax 0.5.0.dev0 checkouts wrote: resume it with the checkout that wrote it"
    f" (config.json names its commit), or delete {out / 'checkpoint.orbax'} to start over"
  )
  (out / "checkpoint.shards" / "1").mkdir(parents=True)
  assert cli.main(["run", *TINY, "--out", str(out)]) == 2
  assert capsys.readouterr().err.strip() == (
    f"error: the checkpoint in {out} was written by several processes; this run has"
    " 1 process(es) with 1 device(s) in all: run it on the same topology, or use another --out"
  )


def test_a_checkpoint_that_does_not_fit_names_the_versions_that_wrote_and_read_it(
  tmp_path, monkeypatch
):
  """One process's file and several processes' folder (here written by one process) both
  record the tsoft_jax version that wrote them; a checkpoint that does not fit the
  study names it beside this one, or says it names none."""
  import jax.numpy as jnp

  carry = {"a": jnp.arange(4.0), "b": jnp.ones((4, 3))}
  other = {"a": jnp.arange(4.0), "c": jnp.ones((4, 3))}
  sharding = engine.agent_sharding(4)
  monkeypatch.setattr(engine, "_writer", lambda: {"tsoft_jax": "0.4.9", "git_commit": "abc"})
  one, sharded = tmp_path / "one", tmp_path / "sharded"
  one.mkdir()
  engine.save_checkpoint(one, carry, 3)
  engine.save_sharded_checkpoint(sharded, carry, 3)
  this = tsoft_jax.__version__
  load_sharded = lambda out, template: engine.load_sharded_checkpoint(out, template, sharding)
  for out, load in ((one, engine.load_checkpoint), (sharded, load_sharded)):
    with pytest.raises(engine.StudyMismatchError) as refused:
      load(out, other)
    assert str(refused.value) == (
      f"the checkpoint in {out} does not fit this study"
      f" (it was written by tsoft_jax 0.4.9, this is {this})"
    )
    restored, chunks = load(out, carry)  # the study it fits resumes
    assert chunks == 3 and np.array_equal(restored["b"], carry["b"])
  monkeypatch.setattr(engine, "_writer", lambda: {"tsoft_jax": this, "git_commit": "abc"})
  engine.save_checkpoint(one, carry, 4)
  with pytest.raises(engine.StudyMismatchError) as refused:
    engine.load_checkpoint(one, other)
  assert str(refused.value) == f"the checkpoint in {one} does not fit this study"


def test_a_damaged_sharded_checkpoint_falls_back_to_the_previous_step(tmp_path, capsys):
  """The checkpoints of several processes (here written and read by one process) hold a
  file per process with its SHA-256, and process 0's step.json: a damaged latest step is
  named in one line, removed, and the previous one restored; with none usable, one line
  says how to start over. Agents sharded over the devices, a replicated leaf and an empty
  one (MJX states hold some) come back as they were."""
  import jax
  import jax.numpy as jnp

  sharding = engine.agent_sharding(4)
  out = tmp_path / "study"
  folder = out / engine.SHARDED_CHECKPOINT_DIR

  def carry_after(chunks):
    carry = {"a": jnp.arange(4.0) + chunks, "b": jnp.full((4, 3), float(chunks))}
    carry = jax.device_put(carry, sharding)
    return {**carry, "empty": jnp.zeros((4, 0)), "shared": jnp.int32(chunks)}

  for chunks in (2, 3, 4):
    engine.save_sharded_checkpoint(out, carry_after(chunks), chunks)
  assert sorted(p.name for p in folder.iterdir()) == ["3", "4"]  # the latest two
  assert sorted(p.name for p in (folder / "4").iterdir()) == ["process_0.msgpack", "step.json"]
  template = carry_after(0)
  restored, chunks = engine.load_sharded_checkpoint(out, template, sharding)
  assert chunks == 4 and capsys.readouterr().err == ""
  jax.tree.map(np.testing.assert_array_equal, restored, carry_after(4))
  assert restored["a"].sharding == sharding

  def damage(step: str) -> None:
    path = folder / step / "process_0.msgpack"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))

  damage("4")
  restored, chunks = engine.load_sharded_checkpoint(out, template, sharding)
  assert chunks == 3 and np.array_equal(restored["b"], np.full((4, 3), 3.0))
  assert capsys.readouterr().err.strip() == (
    f"the checkpoint {folder / '4'} is unusable (process_0.msgpack does not match its"
    f" checksum); resuming from the previous one, {folder / '3'} (chunk 3)"
  )
  assert sorted(p.name for p in folder.iterdir()) == ["3"]
  engine.save_sharded_checkpoint(out, carry_after(4), 4)  # the study writes its chunk 4 again
  damage("3")
  (folder / "4" / "process_0.msgpack").unlink()
  with pytest.raises(engine.StudyMismatchError) as refused:
    engine.load_sharded_checkpoint(out, template, sharding)
  assert str(refused.value) == (
    f"the checkpoint {folder / '4'} is unusable (process_0.msgpack is missing) and the"
    f" checkpoint {folder / '3'} is unusable (process_0.msgpack does not match its checksum),"
    f" and no usable earlier one is kept: to start the study over, delete {folder}, or use"
    " another --out folder"
  )


def test_a_full_disk_keeps_the_previous_sharded_checkpoint(tmp_path, monkeypatch):
  """Several processes' checkpoint (here one process) on a real 1 MiB tmpfs filled after
  the first chunk where this process may mount one, else ENOSPC injected at the fsync: the
  write fails in one line, the earlier chunk's folder stays as it was and nothing half
  written is left; with space again the next save succeeds."""
  import jax.numpy as jnp

  disk = tmp_path / "disk"
  disk.mkdir()
  mounted = subprocess.run(
    ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)], capture_output=True
  ).returncode == 0  # fmt: skip
  out, filler = disk / "study", disk / "filler"
  folder = out / engine.SHARDED_CHECKPOINT_DIR
  carry = {"a": jnp.arange(4096.0)}
  real_fsync = os.fsync

  def fsync(fd):  # the injected fault
    if os.readlink(f"/proc/self/fd/{fd}").endswith(".tmp"):
      raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    real_fsync(fd)

  try:
    engine.save_sharded_checkpoint(out, carry, 1)
    before = {p.name: p.read_bytes() for p in (folder / "1").iterdir()}
    if mounted:  # the real fault: the disk fills up
      with contextlib.suppress(OSError), open(filler, "wb") as f:
        while True:
          f.write(b"\0" * 4096)
          f.flush()
    else:
      monkeypatch.setattr(engine.os, "fsync", fsync)
    with pytest.raises(engine.CheckpointWriteError) as failed:
      engine.save_sharded_checkpoint(out, carry, 2)
    assert failed.value.message == (
      f"could not write the checkpoint after chunk 2 to {folder} (No space left on device);"
      " the checkpoint after chunk 1 is kept: free space (or fix the folder) and run the same"
      " command again on every process to resume"
    )
    assert sorted(p.name for p in folder.iterdir()) == ["1"]
    assert {p.name: p.read_bytes() for p in (folder / "1").iterdir()} == before
    monkeypatch.undo()
    filler.unlink(missing_ok=True)
    engine.save_sharded_checkpoint(out, carry, 2)
    assert sorted(p.name for p in folder.iterdir()) == ["1", "2"]
  finally:
    if mounted:
      subprocess.run(["umount", "-l", str(disk)], capture_output=True)
