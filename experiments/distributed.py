"""Studies over several processes: JAX's multi-controller runtime (`jax.distributed`).

One process per host (or per GPU), every process running the same command; together they
form one global mesh of all their devices, over which the study engine shards the agents
(`experiments.engine`). The processes find each other through a coordinator, given on the
command line or detected from the cluster's environment:

  # two processes on this machine, one CPU device each (two shells, or `&`)
  python -m experiments run ... --cpu-devices 1 --coordinator localhost:12355 \\
      --num-processes 2 --process-id 0
  python -m experiments run ... --cpu-devices 1 --coordinator localhost:12355 \\
      --num-processes 2 --process-id 1

  # under SLURM or Open MPI (`srun`, `mpirun`): the runtime reads the topology itself
  python -m experiments run ... --distributed auto

On CPUs the collectives run over gloo (`jax_cpu_collectives_implementation`); on GPUs over
NCCL. A process that dies is noticed by the others through the coordinator's heartbeat
(`HEARTBEAT_S`): they end instead of waiting for it. JAX's runtime ends them with an abort
and a C++ stack trace, so the command runs its study in a child process (`supervise`) and
says in one line which process was lost and how to resume.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import threading

CHILD_ENV = "TSOFT_JAX_DISTRIBUTED_CHILD"  # set in the supervised child
_FATAL = "the JAX distributed service detected fatal errors"
_LOST = re.compile(r"Task (\d+) heartbeat timeout")
# What a process's end says when another process was lost: the runtime's abort, or a failed
# collective (gloo's socket to the lost peer closed, the coordinator unreachable).
_PEER_LOST = (_FATAL, "heartbeat timeout", "Gloo", "gloo", "Connection closed by peer",
              "UNAVAILABLE", "DEADLINE_EXCEEDED")  # fmt: skip

HEARTBEAT_S = 30  # default: a lost process ends the others' wait after this many seconds
INITIALIZATION_S = 120  # how long a process waits for the others to start


def _positive_int(text: str) -> int:
  if not text.isdigit() or int(text) < 1:
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
  return int(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
  """The device and process-topology flags of every subcommand that trains."""
  parser.add_argument("--cpu-devices", type=_positive_int, default=None,
                      help="XLA CPU devices in this process (default: one per core; read before"
                      " JAX starts, so only from the command line)")  # fmt: skip
  group = parser.add_argument_group("several processes (jax.distributed)")
  group.add_argument(
    "--distributed",
    choices=("off", "auto"),
    default="off",
    help="auto: join the processes the cluster started (SLURM, Open MPI), which"
    " jax.distributed detects; off (default): one process, unless --coordinator is given",
  )
  group.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                     help="process 0's address; with --num-processes and --process-id")  # fmt: skip
  group.add_argument("--num-processes", type=int, default=None, metavar="N")
  group.add_argument("--process-id", type=int, default=None, metavar="I")
  group.add_argument("--heartbeat-timeout", type=int, default=HEARTBEAT_S, metavar="S",
                     help="seconds without a heartbeat after which a process counts as lost"
                     f" and the others stop (default {HEARTBEAT_S})")  # fmt: skip


def initialize(args: argparse.Namespace) -> bool:
  """Joins the processes the flags name, before JAX starts its backends. Returns whether
  this run has several processes. Raises ValueError for an incomplete or bad topology."""
  manual = (args.coordinator, args.num_processes, args.process_id)
  if args.distributed == "off" and all(v is None for v in manual):
    return False
  if args.distributed == "off" and any(v is None for v in manual):
    raise ValueError("--coordinator, --num-processes and --process-id go together")
  if args.distributed == "off" and not 0 <= args.process_id < args.num_processes:
    raise ValueError(f"--process-id must be in [0, {args.num_processes}), got {args.process_id}")
  import jax

  jax.config.update("jax_cpu_collectives_implementation", "gloo")
  kwargs = {
    "heartbeat_timeout_seconds": args.heartbeat_timeout,
    "initialization_timeout": INITIALIZATION_S,
  }
  if args.distributed == "auto":
    jax.distributed.initialize(**kwargs)
  else:
    jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id, **kwargs)
  share_cpu_compilation_cache()
  return jax.process_count() > 1


def _host_cpu() -> bytes:
  """What XLA:CPU compiles for on this host: the machine, and on Linux the first core's
  model and instruction-set flags (an executable compiled for one CPU may not run on another)."""
  import platform

  text = f"{platform.machine()} {platform.processor()}"
  try:
    with open("/proc/cpuinfo") as info:
      lines = info.read().split("\n\n")[0].splitlines()
    text += "".join(line for line in lines if line.startswith(("model name", "flags")))
  except OSError:
    pass
  return text.encode()


def share_cpu_compilation_cache() -> bool:
  """Lets every process of a CPU study load the programs process 0 compiled and cached.

  JAX writes the persistent compilation cache from process 0 only, and on CPU its cache
  key holds a topology fingerprint that differs between the processes of one study (jax
  0.10: `cache_key._hash_accelerator_config`). So every other process missed the cache and
  compiled the study's programs again at each launch: in a resumed two-process launch of
  the suite's tiny study, process 1 spent 49 s of CPU against process 0's 20 s, and process
  0 waited for it (2026-12-22). On CPU the key here hashes the global devices (their ids
  and processes, the same in every process) and this host's CPU (`_host_cpu`: a process on
  another kind of CPU keeps a key of its own). Other platforms keep JAX's key. Returns
  whether the key was changed: False where JAX no longer has that function (the cache then
  works as JAX's does)."""
  try:
    from jax._src import cache_key
  except ImportError:
    return False
  original = getattr(cache_key, "_hash_accelerator_config", None)
  if original is None:
    return False
  if getattr(original, "shares_cpu_programs", False):
    return True
  host = _host_cpu()

  def hash_accelerator_config(hash_obj, accelerators) -> None:
    devices = list(accelerators.flat)
    if not devices or any(device.platform != "cpu" for device in devices):
      return original(hash_obj, accelerators)
    hash_obj.update(repr([(d.id, d.process_index) for d in devices]).encode() + host)

  hash_accelerator_config.shares_cpu_programs = True
  cache_key._hash_accelerator_config = hash_accelerator_config
  return True


def is_primary() -> bool:
  """Whether this is process 0 (the one that writes and prints), or the only process."""
  import jax

  return jax.process_index() == 0


def requested(args: argparse.Namespace) -> bool:
  """Whether the flags ask for several processes."""
  return args.distributed != "off" or args.coordinator is not None


def supervise(
  argv: list[str],
  out_dir: str | None = None,
  heartbeat_s: int = HEARTBEAT_S,
  peer: int | None = None,
) -> int:
  """Runs `python -m experiments *argv` as a child process and returns its exit status.

  The child's output passes through unchanged, except when it ends because another process
  was lost: JAX's runtime aborts it (the heartbeat timed out) or a collective fails under it
  (gloo's connection closed). Then its stack trace or traceback is dropped for one line
  naming the lost process (from the runtime's message, or `peer`: the other one of two),
  and the status is 1. SIGTERM is passed on to the child; Ctrl-C reaches it from the
  terminal (the parent waits for it to save and exit).
  """
  env = dict(os.environ, **{CHILD_ENV: "1"})
  child = subprocess.Popen(
    [sys.executable, "-m", "experiments", *argv], env=env, stdout=subprocess.PIPE,
    stderr=subprocess.PIPE, text=True,
  )  # fmt: skip
  # gloo's "[Gloo] Rank 0 is connected to 1 peer ranks" (C++, on stdout) says nothing to act on.
  relay = threading.Thread(target=_relay_stdout, args=(child.stdout,), daemon=True)
  relay.start()
  previous = {
    signal.SIGTERM: signal.signal(signal.SIGTERM, lambda n, f: child.send_signal(n)),
    signal.SIGINT: signal.signal(signal.SIGINT, signal.SIG_IGN),
  }
  held: list[str] = []  # a traceback or fatal log, held back until the child's end says why
  try:
    for line in child.stderr:
      if held or line.startswith("Traceback (most recent call last)") or _FATAL in line:
        held.append(line)
      else:
        sys.stderr.write(line)
        sys.stderr.flush()
    status = child.wait()
    relay.join()
  finally:
    for number, handler in previous.items():
      signal.signal(number, handler)
  text = "".join(held)
  if status != 0 and any(marker in text for marker in _PEER_LOST):
    found = _LOST.search(text)
    lost = int(found.group(1)) if found else peer
    who = f"process {lost}" if lost is not None else "another process"
    where = f" in {out_dir}" if out_dir else ""
    print(
      f"error: {who} of the study stopped answering (lost, or no heartbeat for {heartbeat_s}"
      f" s), so this process stopped too; the last complete checkpoint{where} is kept: start"
      " every process again with the same command to resume",
      file=sys.stderr,
    )
    return 1
  sys.stderr.write(text)
  return status if status >= 0 else 128 - status


def _relay_stdout(stream) -> None:
  for line in stream:
    if not line.startswith("[Gloo] "):
      sys.stdout.write(line)
      sys.stdout.flush()


def silence_stdout() -> None:
  """Drops this process's standard output, Python's and the C++ libraries' alike (fd 1):
  the processes other than 0 print nothing but errors."""
  sys.stdout.flush()
  devnull = os.open(os.devnull, os.O_WRONLY)
  os.dup2(devnull, 1)
  os.close(devnull)


def other_of_two(args: argparse.Namespace) -> int | None:
  """With two processes given on the command line, the other one's id (the lost one, if
  this one ends because a peer was lost); else None."""
  if args.num_processes == 2 and args.process_id in (0, 1):
    return 1 - args.process_id
  return None


def start(args: argparse.Namespace, child_argv: list[str]) -> int | None:
  """What a training command does first, under `add_arguments`' flags.

  Several processes requested and this is the command itself: runs the study in a
  supervised child (`child_argv`: the command line after `python -m experiments`) and
  returns its exit status. Otherwise (one process, or the child): joins the runtime when
  requested, drops the stdout of every process but 0, and returns None: go on with the
  study. An incomplete topology prints one line and returns 2.
  """
  if requested(args) and os.environ.get(CHILD_ENV) != "1":
    # The study runs in a child, which JAX's runtime may abort when a peer is lost.
    out = getattr(args, "out", None)
    return supervise(child_argv, out and str(out), args.heartbeat_timeout, other_of_two(args))
  try:
    if initialize(args) and not is_primary():
      silence_stdout()
  except ValueError as error:
    print(f"error: {error}", file=sys.stderr)
    return 2
  return None
