"""A study on several processes (jax.distributed, gloo on CPU): two local processes of one
CPU device each write the CSVs of one process with two devices, byte for byte; a study
whose second process is killed ends with one line, one whose second process is preempted
(SIGTERM) stops on both after the same chunk, one whose second process finds its disk full
stops on both in one line, and each resumes to the same CSVs."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# 40 episodes of 10 steps in chunks of 50 steps: 8 chunks, a checkpoint after each.
STUDY = [
  "run", "--task", "cartpole", "--backend", "analytic", "--methods", "none,t-soft",
  "--seeds", "2", "--episodes", "40", "--episode-length", "10", "--hidden-layers", "1",
  "--hidden-units", "8", "--chunk-steps", "50", "--test-episodes", "2", "--quiet",
]  # fmt: skip
CSVS = ("episodes.csv", "scores.csv")


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


# Started with `site` on PYTHONPATH, process 1's checkpoint write of the chunk that the
# file `full` beside it names fails for want of space (ENOSPC at the fsync).
FULL_DISK_HOOK = """
import errno, os
_full = os.path.join(os.path.dirname(__file__), "full")
if b"--process-id\\x001\\x00" in open("/proc/self/cmdline", "rb").read():
  _fsync = os.fsync
  def fsync(fd):
    path = os.readlink(f"/proc/self/fd/{fd}")
    chunk = open(_full).read().strip()
    if path.endswith(f"/{chunk}.tmp/process_1.msgpack.tmp"):
      raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    _fsync(fd)
  os.fsync = fsync
"""


def _start(out: Path, *extra: str, site: Path | None = None) -> subprocess.Popen:
  # The suite's XLA flags (tests/conftest.py: faster compiles) and the CLI's, which it adds
  # to them: every launch compiles, and the bytes are compared between launches under the
  # same flags.
  env = dict(os.environ, JAX_PLATFORMS="cpu")
  if site is not None:
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), env.get("PYTHONPATH")]))
  return subprocess.Popen(
    [sys.executable, "-m", "experiments", *STUDY, "--out", str(out), *extra],
    cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    start_new_session=True,  # its own process group: a kill takes the command and its child
  )  # fmt: skip


def _two_processes(out: Path, site: Path | None = None) -> list[subprocess.Popen]:
  topology = ["--cpu-devices", "1", "--coordinator", f"localhost:{_free_port()}",
              "--num-processes", "2", "--heartbeat-timeout", "5"]  # fmt: skip
  return [_start(out, *topology, "--process-id", str(i), site=site) for i in (1, 0)][::-1]


def _steps(folder: Path) -> list[int]:
  """The chunks whose checkpoint is complete (a chunk's folder is renamed to its number
  when every process has written its file)."""
  if not folder.is_dir():
    return []
  return sorted(int(p.name) for p in folder.iterdir() if p.name.isdigit())


def _wait_until(ready, timeout: float = 240) -> None:
  deadline = time.time() + timeout
  while time.time() < deadline and not ready():
    time.sleep(0.1)


def _finish(process: subprocess.Popen, timeout: float = 300) -> tuple[int, str, str]:
  out, err = process.communicate(timeout=timeout)
  return process.returncode, out, err


@pytest.fixture(scope="module")
def one_process(tmp_path_factory) -> Path:
  """The study on one process with two CPU devices."""
  out = tmp_path_factory.mktemp("one") / "study"
  code, _, err = _finish(_start(out, "--cpu-devices", "2"))
  assert code == 0, err[-3000:]
  return out


def test_two_processes_killed_and_resumed_write_one_process_csvs_byte_for_byte(
  one_process, tmp_path
):
  """Two processes of one device each. Process 1's disk fills at its second checkpoint
  (ENOSPC injected at its writes' fsync: a real full disk would fail both), and both stop in
  the same line, the chunk before kept. The same two commands resume; process 1 is killed
  (SIGKILL, its whole process group: a lost node) after their first checkpoint, and process
  0 ends in one line. Resumed, process 1 alone is preempted (SIGTERM) once they have saved a
  chunk, and both stop after the same chunk, saved, process 0 saying so in one line. Process
  1's file of that chunk is then damaged, and the same commands again name it, go back a
  chunk and finish the study with the CSVs of one process with two devices, byte for byte
  (the per-device programs are the same). One test for all: each launch starts JAX and
  traces its programs (process 1 loads process 0's from the cache)."""
  out = tmp_path / "two"
  steps = out / "checkpoint.shards"
  # Process 1's disk is full for the second chunk it saves (injected): both stop there in the
  # same line, none waits for the other, the chunk before is kept and nothing half written
  # is left.
  site = tmp_path / "site"
  site.mkdir()
  (site / "sitecustomize.py").write_text(FULL_DISK_HOOK)
  (site / "full").write_text("2")
  (code0, _, err0), (code1, _, err1) = (_finish(p) for p in _two_processes(out, site))
  assert (code0, code1) == (1, 1), (err0 + err1)[-3000:]
  line = (
    f"error: could not write the checkpoint after chunk 2 to {steps} (process 1: No space left"
    " on device); the checkpoint after chunk 1 is kept: free space (or fix the folder) and run"
    " the same command again on every process to resume"
  )
  assert err0.strip().splitlines()[-1] == line and err1.strip().splitlines()[-1] == line
  assert "Traceback" not in err0 + err1 and "Check failure" not in err0 + err1
  assert sorted(p.name for p in steps.iterdir()) == ["1"]
  # The same commands resume; process 1 is killed once they have saved a chunk of their own.
  first, second = _two_processes(out)
  _wait_until(lambda: _steps(steps)[-1] > 1)
  os.killpg(second.pid, signal.SIGKILL)  # as a lost node: the command and its study
  killed = time.time()
  code, _, err = _finish(first, timeout=180)
  waited = time.time() - killed
  if code == 0:  # process 0 had finished before the kill: nothing to test
    pytest.skip("the study finished before its second process was killed")
  assert code == 1, err[-3000:]
  lines = [line for line in err.splitlines() if line.strip()]
  # Process 1 is named: by the runtime's heartbeat message, or as the other of two processes
  # when a collective failed first (gloo's connection closed).
  assert lines[-1].startswith("error: process 1 of the study stopped answering"), lines[-5:]
  assert "start every process again with the same command to resume" in lines[-1]
  assert "Check failure stack trace" not in err and waited < 60
  _finish(second)
  # The same command on both resumes; SIGTERM to process 1's command (which passes it on to
  # its study) once the resumed study has saved a chunk of its own.
  restored = _steps(steps)[-1]
  first, second = _two_processes(out)
  _wait_until(lambda: _steps(steps)[-1] > restored)
  second.send_signal(signal.SIGTERM)
  (code0, _, err0), (code1, out1, err1) = _finish(first), _finish(second)
  assert (code0, code1) == (143, 143), (err0 + err1)[-3000:]
  kept = _steps(steps)[-1]
  assert 8 > kept > restored  # a chunk left to resume
  assert err0.strip().splitlines()[-1] == (
    f"stopped by SIGTERM: the checkpoint after chunk {kept} is in {out}; run the same"
    " command again to resume"
  )
  assert out1 == "" and "stopped by" not in err1 and "Traceback" not in err1
  # Process 1's file of the latest chunk is damaged (a flipped byte): the same command on
  # both processes names it in one line and resumes from the chunk before, to the end.
  shard = steps / str(kept) / "process_1.msgpack"
  data = bytearray(shard.read_bytes())
  data[len(data) // 2] ^= 0xFF
  shard.write_bytes(bytes(data))
  (code0, out0, err0), (code1, out1, err1) = (_finish(p) for p in _two_processes(out))
  assert (code0, code1) == (0, 0), (err0 + err1)[-3000:]
  assert err0.strip().splitlines()[0] == (
    f"the checkpoint {steps / str(kept)} is unusable (process_1.msgpack does not match its"
    f" checksum); resuming from the previous one, {steps / str(kept - 1)} (chunk {kept - 1})"
  )
  for name in CSVS:
    assert (out / name).read_bytes() == (one_process / name).read_bytes(), name
  written = json.loads((out / "config.json").read_text())
  assert written["processes"] == 2 and written["earlier_runs"]
  assert out0.startswith("results: ") and f"{out}/summary.md" in out0  # no gloo line
  assert out1 == "" and "Traceback" not in err1  # process 1 prints nothing
  assert sorted(p.name for p in steps.iterdir()) == ["7", "8"]  # the latest two chunks


@pytest.mark.parametrize("command", ["run", "reproduce", "offpolicy", "selection"])
def test_every_command_that_trains_takes_the_topology(command, capsys):
  from experiments import __main__ as cli

  argv = [command, "run", "--help"] if command in ("offpolicy", "selection") else [command, "-h"]
  with pytest.raises(SystemExit) as exited:
    cli.main(argv)
  assert exited.value.code == 0
  shown = capsys.readouterr().out
  for flag in ("--coordinator", "--num-processes", "--process-id", "--distributed",
               "--cpu-devices", "--heartbeat-timeout"):  # fmt: skip
    assert flag in shown, (command, flag)


def test_the_cpu_cache_key_part_that_studies_replace_is_still_in_jax():
  """`distributed.share_cpu_compilation_cache` replaces JAX's hash of the devices in its
  cache key. If a JAX of the lock renames it, the multi-process launches above still pass,
  only slower (every process but 0 compiles): this says so. Not called here, since changing
  the key in this worker would make it miss the programs the other worker cached."""
  import inspect

  from jax._src import cache_key

  hash_devices = cache_key._hash_accelerator_config
  assert list(inspect.signature(hash_devices).parameters) == ["hash_obj", "accelerators"]
