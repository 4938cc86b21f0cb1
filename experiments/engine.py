"""The study engine: one host loop for every agent family.

A family (the paper's actor-critic in `experiments.study`, rejax's SAC and TD3 in
`experiments.offpolicy`) supplies a `Family`: jittable functions over a leading agent
axis (init, one chunk of steps, an evaluation) and a few host-side hooks (its progress
counts, how its results are written, what its checkpoint keeps). `run(family, out_dir)`
gives every family the same things:

- the functions compiled once, the agents sharded over the devices (`agent_sharding`), each
  device running its own agents' program (`per_device`);
- a progress line after each chunk with agent-steps/s and the time remaining;
- an atomic checkpoint of the whole carry after each chunk, and a resume from it that ends
  with the results of an uninterrupted run (Ctrl-C and `kill -9` leave it usable; SIGTERM
  lets the running chunk end and saves it: `Preempted`, exit status 143);
- one writer per output folder (`exclusive`: a lock file naming its holder);
- `config.json`: the study as the family describes it, and the provenance of what ran
  (commit, versions, machine, start of each stretch, earlier stretches of a resumed study).

Several processes (`jax.distributed`, `experiments.distributed`): the agents are sharded
over the global mesh of every process's devices, each process places only its own agents'
inputs and no step exchanges anything between processes (`per_device`), the host reads per
chunk only the few per-agent counters `Family.progress` names (gathered to every process,
so all of them decide together when the study ends), each process saves and restores its
own agents' shards (a file each, `save_sharded_checkpoint`), and process 0 alone
writes config.json, the results and the progress line.

The engine knows nothing of any agent: a new family is a new `Family`, a new rule for all
of them (a lock, a checksum) is one change here.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import fcntl
import functools
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import tsoft_jax
from experiments.compat import installed_versions
from experiments.config import CHECKPOINT_FILE, CONFIG_FILE

SHARDED_CHECKPOINT_DIR = "checkpoint.shards"  # several processes: a folder per chunk, a file each
ORBAX_CHECKPOINT_DIR = "checkpoint.orbax"  # what early 0.5.0.dev0 checkouts wrote instead: refused

__all__ = [
  "CHECKPOINT_FILE",
  "CONFIG_FILE",
  "LOCK_FILE",
  "PREVIOUS_CHECKPOINT_FILE",
  "SHARDED_CHECKPOINT_DIR",
  "CheckpointWriteError",
  "Counts",
  "Family",
  "Preempted",
  "Progress",
  "StudyInUseError",
  "StudyMismatchError",
  "agent_sharding",
  "compile_family",
  "compiled_program",
  "exclusive",
  "has_checkpoint",
  "host_view",
  "is_primary",
  "load_checkpoint",
  "machine_description",
  "package_versions",
  "prepare_out_dir",
  "record_timing",
  "run",
  "save_checkpoint",
  "source_revision",
]


class StudyMismatchError(ValueError):
  """The output folder holds a different study's checkpoint."""


class CheckpointWriteError(SystemExit):
  """A checkpoint could not be written (a full disk, a folder gone read-only): the study
  stops, its previous checkpoint intact. `run` prints `message` as one line; uncaught, it
  exits with status 1 and no traceback."""

  def __init__(self, message: str):
    super().__init__(1)
    self.message = message


class StudyInUseError(ValueError):
  """Another live process holds the output folder's lock (`exclusive`)."""


class Preempted(SystemExit):
  """The study stopped at a signal (SIGTERM) after its running chunk and that chunk's
  checkpoint: the same command resumes it. Uncaught, it exits with the conventional status,
  128 + the signal's number (143 for SIGTERM), and no traceback."""

  def __init__(self, signum: int, chunks: int, out_dir: Path):
    super().__init__(128 + signum)
    self.signum, self.chunks, self.out_dir = signum, chunks, out_dir


class Counts(NamedTuple):
  """A carry's progress, read on the host after each chunk.

  share: the agents' mean share of their budgets done (0..1); slowest: the smallest share
  (the study ends with it); items: what the progress line counts (episodes, evaluations);
  steps: environment steps taken, summed over agents; finished: every agent is done.
  """

  share: float
  slowest: float
  items: int
  steps: int
  finished: bool


def _identity(tree, template=None):
  return tree


@dataclasses.dataclass(frozen=True, eq=False)
class Family:
  """What an agent family gives the engine. Hashed by identity: build it once per study
  (a cached factory), and the engine compiles it once.

  Attributes:
    name: the family, for messages ("actor-critic", "sac").
    init: `inputs -> carry`, jittable; every leaf of both has the agents on axis 0.
    run_chunk: `(carry, inputs) -> carry`, jittable: one chunk of steps for every agent.
    evaluate: `(carry, inputs) -> scores`, jittable: run once the budget is done.
    progress: `carry -> the few per-agent arrays counts reads` (e.g. episodes and steps);
      the engine brings them to the host after each chunk (from every process).
    counts: `progress on the host -> Counts` (NumPy arrays in, Python numbers out).
    outputs: `carry -> the per-agent arrays the results are written from`, brought to the
      host once, at the end (default: none; the scores always are).
    max_chunks: the most chunks the study can take (a bound on the loop; a study that is
      not `finished` after them is left unfinished).
    unit: what `Counts.items` counts, for the progress line.
    to_checkpoint: `carry -> carry-shaped tree` of what the checkpoint stores (default: all
      of it); a family may trim leaves (a replay buffer's unfilled rows).
    from_checkpoint: `(stored, template) -> carry`, the inverse: `template` is the carry's
      shapes (`jax.ShapeDtypeStruct` leaves).
  """

  name: str
  init: Callable[[Any], Any]
  run_chunk: Callable[[Any, Any], Any]
  evaluate: Callable[[Any, Any], Any]
  progress: Callable[[Any], Any]
  counts: Callable[[Any], Counts]
  max_chunks: int
  outputs: Callable[[Any], Any] = lambda carry: None
  unit: str = "episodes"
  to_checkpoint: Callable[[Any], Any] = _identity
  from_checkpoint: Callable[[Any, Any], Any] = _identity


def agent_sharding(n_agents: int, devices: Sequence[jax.Device] | None = None) -> NamedSharding:
  """Shards a leading agent axis over the devices: one program, each device its agents.

  Every array of a study (the inputs, the carry, the scores) has the agents on its leading
  axis, so one `NamedSharding` serves as the `in_shardings` and `out_shardings` of `init`,
  `run_chunk` and `evaluate`. The agents are independent, and each device runs its own
  (`per_device`). The numbers are one device's to float rounding per step (a device's
  batch of agents is smaller, and XLA vectorises a few operations differently, which over a
  long run grows into another sample of the same study: compare runs made on the same
  number of devices).
  The agents are split over the largest number of the devices that divides their count. On
  a CPU, more than one device needs `XLA_FLAGS=--xla_force_host_platform_device_count=N`
  before JAX starts (the CLI sets it to the number of cores).

  Args:
    n_agents: the length of the agent axis.
    devices: the devices to use; default `jax.devices()`.
  """
  devices = list(jax.devices() if devices is None else devices)
  if n_agents < 1 or not devices:
    raise ValueError(f"need at least one agent and one device, got {n_agents} and {devices}")
  count = max(d for d in range(1, len(devices) + 1) if n_agents % d == 0)
  if jax.process_count() > 1 and count != len(devices):
    raise ValueError(
      f"{n_agents} agents do not split evenly over the {len(devices)} devices of"
      f" {jax.process_count()} processes; use a multiple of {len(devices)} agents"
    )
  mesh = Mesh(np.array(devices[:count]), ("agents",))
  return NamedSharding(mesh, PartitionSpec("agents"))


def is_primary() -> bool:
  """Whether this process writes the study's files and prints (process 0; the only one
  without `jax.distributed`)."""
  return jax.process_index() == 0


def host_view(tree: Any) -> Any:
  """`tree`'s arrays as NumPy arrays on this host, whole: with several processes, every
  process's shards gathered to every process (a collective: all of them call it)."""
  if jax.process_count() == 1:
    return jax.device_get(tree)
  return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def _wait_for_every_process(name: str, timeout_s: int = 3600) -> None:
  """A barrier on the coordinator, not a collective: gloo gives its first collective 30 s
  for every process to arrive, and a process whose programs come from the compilation
  cache is minutes ahead of one that compiles them."""
  from jax._src import distributed as jax_distributed  # the runtime's client: no public API

  jax_distributed.global_state.client.wait_at_barrier(f"tsoft_jax_{name}", timeout_s * 1000)


def place_inputs(inputs: Any, sharding: NamedSharding) -> Any:
  """The agents' inputs (host arrays, agents on axis 0) on the devices of `sharding`; with
  several processes each process places only its own agents' rows."""
  if jax.process_count() == 1:
    return jax.device_put(inputs, sharding)

  def local(x):
    x = np.asarray(x)
    rows = [index[0] for index in sharding.addressable_devices_indices_map(x.shape).values()]
    start = min(r.start or 0 for r in rows)
    stop = max(x.shape[0] if r.stop is None else r.stop for r in rows)
    return jax.make_array_from_process_local_data(sharding, x[start:stop], x.shape)

  return jax.tree.map(local, inputs)


# --- provenance -------------------------------------------------------------------------


def package_versions(names: Sequence[str] = ()) -> dict:
  """The versions that ran: tsoft_jax's from the imported code, the rest from metadata.

  (Installed metadata can be stale for an editable install: one of the 2026-12-14 studies
  recorded tsoft_jax 0.1.0 while the code was 0.2.0.) `names` adds packages to the
  default list (jax, jaxlib, optax, chex, flax, brax, mujoco, mujoco-mjx, numpy).
  """
  default = ("jax", "jaxlib", "optax", "chex", "flax", "brax", "mujoco", "mujoco-mjx", "numpy")
  names = tuple(dict.fromkeys((*default, *names)))
  return {"tsoft_jax": tsoft_jax.__version__, **installed_versions(names)}


def source_revision() -> dict:
  """The git commit of the code that runs, and whether its tree had uncommitted changes.

  Both None outside a git checkout (or without git). `dirty` counts tracked and untracked
  files alike, except the ignored ones (runs/, checkpoints).
  """
  root = Path(__file__).resolve().parent.parent
  try:
    commit = subprocess.run(
      ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
    ).stdout.strip()
    status = subprocess.run(
      ["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, check=True
    ).stdout
  except (OSError, subprocess.CalledProcessError):
    return {"git_commit": None, "git_dirty": None}
  return {"git_commit": commit, "git_dirty": bool(status.strip())}


def machine_description() -> dict:
  """The machine that runs: its CPU (model name, family / model / stepping, vector
  instruction sets), core count and operating system.

  Results are deterministic for a machine, a program and a device count, and XLA:CPU rounds
  differently on another CPU — two VMs that both call themselves "AMD EPYC" gave Ant other
  trajectories from the first episode (docs/reproduction.md, "Provenance") — so a study
  records where it ran, with the details that tell such CPUs apart.
  """
  import platform

  first = {}  # the first processor's block of /proc/cpuinfo: a VM's cores are alike
  with contextlib.suppress(OSError):
    for line in Path("/proc/cpuinfo").read_text().splitlines():
      if not line.strip():
        break
      key, _, value = line.partition(":")
      first[key.strip()] = value.strip()
  found = {"cpu": first.get("model name") or platform.processor() or platform.machine()}
  for key, name in (("cpu family", "family"), ("model", "model"), ("stepping", "stepping")):
    if key in first:
      found[name] = first[key]
  if "flags" in first:
    found["simd"] = sorted(f for f in first["flags"].split() if f.startswith(("avx", "fma", "amx")))
  return {**found, "cores": os.cpu_count(), "system": platform.platform()}


# --- the output folder -----------------------------------------------------------------


def prepare_out_dir(
  out_dir: Path,
  study: dict,
  *,
  agents: list[dict],
  rerun: str,
  normalise: Callable[[dict], dict] = _identity,
  versions: Sequence[str] = (),
  results_file: str = "scores.csv",
  extends: Callable[[dict], bool] | None = None,
) -> bool:
  """Checks `out_dir` against the study and writes its config.json. Returns: resume?

  Args:
    out_dir: the output folder (created).
    study: the study as its family describes it (config.json's "study").
    agents: one dict per agent, in the carry's order (config.json's "agents").
    rerun: the command that runs the study again.
    normalise: brings an existing folder's "study" to today's form (fields added since
      take their defaults); raising KeyError / TypeError / ValueError leaves it as it is.
    versions: packages to record beside the default ones (`package_versions`).
    results_file: a file the finished study writes: a folder holding it (or a checkpoint)
      of another study is refused.
    extends: `existing study -> bool`: whether this study may continue the folder's other
      study from its checkpoint (a longer budget of the same agents). The folder's study
      is then recorded in config.json's "extended_from", oldest first.

  Raises StudyMismatchError, touching nothing, if the folder holds another study.
  """
  if is_primary():
    out_dir.mkdir(parents=True, exist_ok=True)
  config_path = out_dir / CONFIG_FILE
  resume = has_checkpoint(out_dir)
  earlier_runs, extended_from = [], []
  if config_path.exists():
    written = json.loads(config_path.read_text())
    existing = written.get("study")
    with contextlib.suppress(KeyError, TypeError, ValueError):
      existing = normalise(existing)
    extended_from = list(written.get("extended_from", []))
    if existing != study and resume and extends is not None and extends(existing):
      extended_from.append(existing)
    elif existing != study and (resume or (out_dir / results_file).exists()):
      raise StudyMismatchError(
        f"{out_dir} holds a different study (its {CONFIG_FILE} differs from this one); "
        "use another --out folder or delete that one"
      )
    if resume:
      # A resumed study keeps the provenance of the code that ran its earlier chunks.
      earlier_runs = [*written.get("earlier_runs", []), *_provenance_of(written)]
  elif resume:
    raise StudyMismatchError(
      f"{out_dir} has a checkpoint but no {CONFIG_FILE}; refusing to reuse it"
    )
  provenance = {
    "source": source_revision(),
    "versions": package_versions(versions),
    "machine": machine_description(),
    # This stretch's start (UTC); a resumed study keeps its earlier stretches' below.
    "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
  }
  distinct = []
  for entry in earlier_runs:
    if entry != provenance and entry not in distinct:
      distinct.append(entry)
  payload = {
    "study": study,
    "agents": agents,
    **provenance,
    # Other code or versions that ran earlier chunks of this study (resumed), oldest first.
    "earlier_runs": distinct,
    **({"extended_from": extended_from} if extended_from else {}),
    "rerun": rerun,
  }
  if jax.process_count() > 1:
    payload["processes"] = jax.process_count()
  if is_primary():  # every process has checked the folder alike; one writes it
    atomic_write(config_path, json.dumps(payload, indent=2).encode())
  return resume


LOCK_FILE = ".lock"


def _lock_holder(path: Path) -> dict | None:
  try:
    return json.loads(path.read_text())
  except (OSError, ValueError):
    return None  # gone, or written halfway (its writer is between create and write)


def _alive(pid: int) -> bool:
  try:
    os.kill(pid, 0)
  except ProcessLookupError:
    return False
  except PermissionError:  # another user's live process
    return True
  return True


@contextlib.contextmanager
def exclusive(out_dir: Path):
  """Holds `out_dir`'s lock while the block runs: one writer per output folder.

  The lock is the file `out_dir/.lock`, held with `flock` (so the kernel releases it when its
  holder dies, however it dies) and holding the host, PID and start of its holder; process 0
  takes it for every process of the study. A second launch raises `StudyInUseError` naming
  the holder. Every decision about the file is taken under the flock, so of several
  launches at once exactly one wins, a stale lock included. A lock file whose flock is free
  is taken over, with a line saying so, when its PID is gone from this host (a killed run)
  or the same SLURM job wrote it (a requeued job, which may run on another host); otherwise
  it is still refused: its holder may be live on another host, where the flock may not
  reach (a filesystem that keeps locks per node), or a version of this code that locked
  without flock. So on a filesystem shared between hosts a second launch from any host is
  refused, and a lock left by a lost host is deleted by hand. The folder is created first (a
  folder that cannot be created raises `ValueError` naming it). The lock is removed when the
  block ends, however it ends. A folder where the lock cannot be written raises `ValueError`
  naming it.
  """
  out_dir = Path(out_dir)
  if not is_primary():
    yield
    return
  try:
    out_dir.mkdir(parents=True, exist_ok=True)
  except OSError as error:
    raise ValueError(f"cannot create the output folder {out_dir}: {error.strerror}") from None
  path = out_dir / LOCK_FILE
  mine = {
    "host": socket.gethostname(),
    "pid": os.getpid(),
    "started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    # A requeued SLURM job keeps its id and may start on another host.
    "slurm_job": os.environ.get("SLURM_JOB_ID"),
  }
  fd = _take_lock(path, mine)
  try:
    yield
  finally:
    if fd is not None:
      if _inode(path) == os.fstat(fd).st_ino:  # still ours (not deleted by hand and retaken)
        path.unlink()  # before the flock goes, so that a later launch makes a new file
      os.close(fd)


def _inode(path: Path) -> int | None:
  try:
    return os.stat(path).st_ino
  except FileNotFoundError:
    return None


def _in_use(path: Path, holder: dict) -> StudyInUseError:
  return StudyInUseError(
    f"{path.parent} is in use by PID {holder.get('pid')} on {holder.get('host')} since"
    f" {holder.get('started')} (its lock: {path}); wait for it to end, or use another"
    " --out folder; delete the lock only if that process is gone"
  )


def _take_lock(path: Path, mine: dict) -> int | None:
  """Takes the lock: the open descriptor that holds its flock, or None if this process
  holds it already (a nested `exclusive`)."""
  holder = _lock_holder(path)
  if holder and (holder.get("host"), holder.get("pid")) == (mine["host"], mine["pid"]):
    return None
  for _ in range(3):  # again if the file was removed between our open and our flock
    try:
      fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as error:  # a read-only or foreign folder: nothing can be written there
      reason = error.strerror
      raise ValueError(f"cannot write in the output folder {path.parent}: {reason}") from None
    try:
      fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      os.close(fd)
      time.sleep(0.1)  # a holder that has just taken it may not have written it yet
      raise _in_use(path, _lock_holder(path) or {}) from None
    except OSError:
      pass  # no flock on this filesystem: the holder's file alone decides, as below
    if _inode(path) != os.fstat(fd).st_ino:  # its last holder removed it: open the new one
      os.close(fd)
      continue
    holder = _lock_holder(path)
    if holder:
      same_host = holder.get("host") == mine["host"]
      stale = same_host and isinstance(holder.get("pid"), int) and not _alive(holder["pid"])
      requeued = mine["slurm_job"] is not None and holder.get("slurm_job") == mine["slurm_job"]
      if not (stale or requeued):
        os.close(fd)
        raise _in_use(path, holder)
      gone = "is gone from this host" if stale else f"ran in this SLURM job ({mine['slurm_job']})"
      print(
        f"taking over the lock of {path.parent}: its holder, PID {holder['pid']} (started"
        f" {holder.get('started')}), {gone}",
        file=sys.stderr,
      )
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(mine).encode(), 0)
    os.fsync(fd)
    return fd
  raise StudyInUseError(f"could not take the lock {path}: other launches are taking it")


def has_checkpoint(out_dir: Path) -> bool:
  """Whether `out_dir` holds a checkpoint: one process's file, or several processes'
  sharded folder with a complete chunk in it."""
  return (
    (out_dir / CHECKPOINT_FILE).exists()
    or (out_dir / PREVIOUS_CHECKPOINT_FILE).exists()
    or bool(_sharded_steps(out_dir))
    or bool(_sharded_steps(out_dir, ORBAX_CHECKPOINT_DIR))  # refused by name on resume
  )


def _provenance_of(written: dict) -> list[dict]:
  """The source, versions, machine and start an existing config.json recorded (none if it
  has none of them)."""
  entry = {k: written[k] for k in ("source", "versions", "machine", "started") if k in written}
  return [entry] if entry else []


def record_timing(out_dir: Path, timing: dict) -> None:
  """Adds this stretch's timing (`run`'s "timing") to config.json (process 0)."""
  if not is_primary():
    return
  path = out_dir / CONFIG_FILE
  written = json.loads(path.read_text())
  written["timing"] = timing
  atomic_write(path, json.dumps(written, indent=2).encode())


def atomic_write(path: Path, data: bytes) -> None:
  """Writes `data` to a temporary beside `path`, syncs it, then renames it over `path`."""
  tmp = path.with_suffix(path.suffix + ".tmp")
  _write_synced(tmp, data)
  os.replace(tmp, path)


def _write_synced(path: Path, data: bytes) -> None:
  """Writes `data` to `path` and syncs it to the disk before returning."""
  with open(path, "wb") as f:
    f.write(data)
    f.flush()
    os.fsync(f.fileno())


# --- checkpoints ------------------------------------------------------------------------


PREVIOUS_CHECKPOINT_FILE = "checkpoint.previous.msgpack"


@functools.cache
def _writer() -> dict:
  """The code that writes this process's checkpoints (stored in each one)."""
  return {"tsoft_jax": tsoft_jax.__version__, "git_commit": source_revision()["git_commit"]}


def _sealed(state: dict) -> bytes:
  """A checkpoint file's bytes: `state` with its SHA-256 and the code that wrote it."""
  payload = serialization.msgpack_serialize(state)
  return serialization.msgpack_serialize(
    {"sha256": hashlib.sha256(payload).hexdigest(), "written_by": _writer(), "payload": payload}
  )


def _write_checked(path: Path, data: bytes) -> None:
  """Writes and syncs `data`, then reads it back: an OSError if any of it failed."""
  _write_synced(path, data)
  if path.read_bytes() != data:  # what was written reads back whole
    raise OSError(0, "it did not read back as written")


def save_checkpoint(out_dir: Path, carry: Any, chunks: int) -> None:
  """Writes the carry's leaves (any pytree: Brax and MJX states included), with a SHA-256
  of them and the code that wrote them, to a temporary file; reads it back and compares;
  then keeps the current checkpoint as the previous one and renames the new one over it.

  A write that fails (a full disk) leaves both earlier files as they were and raises
  `CheckpointWriteError` with one line to show.
  """
  leaves = jax.tree.leaves(jax.device_get(carry))
  state = {
    "leaves": {str(i): np.asarray(leaf) for i, leaf in enumerate(leaves)},
    "paths": _leaf_paths(carry),
    "chunks": chunks,
  }
  data = _sealed(state)
  path = out_dir / CHECKPOINT_FILE
  tmp = path.with_suffix(path.suffix + ".tmp")
  try:
    _write_checked(tmp, data)
  except OSError as error:
    tmp.unlink(missing_ok=True)
    reason = error.strerror or str(error)
    kept = f"the checkpoint after chunk {chunks - 1} is kept" if chunks > 1 else "none was kept"
    raise CheckpointWriteError(
      f"could not write the checkpoint after chunk {chunks} to {path} ({reason}); {kept}:"
      " free space (or fix the folder) and run the same command again to resume"
    ) from None
  if path.exists():
    os.replace(path, out_dir / PREVIOUS_CHECKPOINT_FILE)
  os.replace(tmp, path)


class CorruptCheckpointError(ValueError):
  """A checkpoint file that cannot be read or whose checksum does not match."""


def _read_checkpoint(path: Path) -> dict:
  """A checkpoint file's state, checked against its SHA-256 (a file written before
  checksums, tsoft_jax 0.4, is read as it is). Raises CorruptCheckpointError."""
  try:
    outer = serialization.msgpack_restore(path.read_bytes())
  except Exception as error:  # msgpack raises several types for truncated or foreign bytes
    raise CorruptCheckpointError(f"it cannot be read: {error}") from None
  if not isinstance(outer, dict):
    raise CorruptCheckpointError("it is not a checkpoint")
  if "payload" not in outer:
    if "leaves" not in outer:
      raise CorruptCheckpointError("it is not a checkpoint")
    return outer
  if hashlib.sha256(outer["payload"]).hexdigest() != outer.get("sha256"):
    raise CorruptCheckpointError("its checksum does not match its contents")
  try:
    state = serialization.msgpack_restore(outer["payload"])
  except Exception as error:
    raise CorruptCheckpointError(f"it cannot be read: {error}") from None
  state["written_by"] = outer.get("written_by", {})
  return state


def _usable_checkpoint(out_dir: Path) -> dict:
  """The latest checkpoint's state; a corrupt one is named in one line and the previous
  one is used instead; with none usable, one line says how to start over."""
  latest, previous = out_dir / CHECKPOINT_FILE, out_dir / PREVIOUS_CHECKPOINT_FILE
  problem = None
  if latest.exists():
    try:
      return _read_checkpoint(latest)
    except CorruptCheckpointError as error:
      problem = f"the checkpoint {latest} is unusable ({error})"
  if previous.exists():
    try:
      state = _read_checkpoint(previous)
    except CorruptCheckpointError as error:
      problem = f"{problem + ' and ' if problem else ''}{previous} is unusable too ({error})"
    else:
      if problem and is_primary():
        print(
          f"{problem}; resuming from the previous one, {previous} (chunk {state['chunks']})",
          file=sys.stderr,
        )
      return state
  raise StudyMismatchError(
    f"{problem or f'no checkpoint in {out_dir}'}, and no usable earlier one is kept: to start"
    f" the study over, delete {latest.name} and {previous.name} in {out_dir}, or use another"
    " --out folder"
  )


def _misfit(out_dir: Path, state: dict) -> StudyMismatchError:
  """The error for a checkpoint that does not fit the study, naming the tsoft_jax version
  that wrote it where it is not this one (its `written_by`, absent before 0.5)."""
  written, this = state.get("written_by", {}).get("tsoft_jax"), tsoft_jax.__version__
  if written is None:
    versions = f" (it names no version: tsoft_jax 0.4 or an early 0.5 wrote it; this is {this})"
  else:
    versions = f" (it was written by tsoft_jax {written}, this is {this})"
  return StudyMismatchError(
    f"the checkpoint in {out_dir} does not fit this study" + (versions if written != this else "")
  )


def _leaf_paths(tree) -> str:
  """The leaves' key paths: a structure fingerprint that is the same in every process
  (a treedef's repr can hold object addresses)."""
  flat, _ = jax.tree_util.tree_flatten_with_path(tree)
  return ";".join(jax.tree_util.keystr(path) for path, _ in flat)


def load_checkpoint(
  out_dir: Path, template: Any, from_checkpoint: Callable[[Any, Any], Any] = _identity
) -> tuple[Any, int]:
  """Restores a carry shaped like `template`; a checkpoint of another shape is refused.

  `from_checkpoint(stored, template)` undoes a family's `to_checkpoint` (trimmed leaves)."""
  state = _usable_checkpoint(out_dir)
  misfit = _misfit(out_dir, state)
  leaves, treedef = jax.tree.flatten(template)
  stored = [state["leaves"][str(i)] for i in range(len(state["leaves"]))]
  if state.get("paths") != _leaf_paths(template) or len(stored) != len(leaves):
    raise misfit
  try:
    restored = jax.tree.leaves(from_checkpoint(jax.tree.unflatten(treedef, stored), template))
  except ValueError as error:
    raise misfit from error
  shapes_match = len(restored) == len(leaves) and all(
    np.shape(a) == np.shape(b) and np.asarray(a).dtype == np.dtype(b.dtype)
    for a, b in zip(restored, leaves, strict=False)
  )
  if not shapes_match:
    raise misfit
  carry = jax.tree.unflatten(treedef, [jnp.asarray(leaf) for leaf in restored])
  return carry, int(state["chunks"])


def _sharded_steps(out_dir: Path, name: str = SHARDED_CHECKPOINT_DIR) -> list[int]:
  """The chunks whose sharded checkpoint is complete: process 0 renames a chunk's folder
  from `<chunk>.tmp` to its number once every process has written its file."""
  folder = Path(out_dir) / name
  if not folder.is_dir():
    return []
  return sorted(int(p.name) for p in folder.iterdir() if p.name.isdigit())


def _topology() -> dict:
  return {"processes": jax.process_count(), "devices": jax.device_count()}


def _topology_text(topology: dict) -> str:
  return f"{topology['processes']} process(es) with {topology['devices']} device(s) in all"


def _shard_file(step: Path, process: int) -> Path:
  return step / f"process_{process}.msgpack"


def _block_key(index: tuple, shape: tuple) -> str:
  """Where a shard lies in its array, as text (msgpack's keys): `start:stop` per axis."""
  places = zip(index, shape, strict=True)
  return ",".join(f"{s.start or 0}:{n if s.stop is None else s.stop}" for s, n in places)


def _local_blocks(leaf: jax.Array) -> dict[str, np.ndarray]:
  """This process's shards of `leaf` by their place (a replicated one once)."""
  return {_block_key(s.index, leaf.shape): np.asarray(s.data) for s in leaf.addressable_shards}


def _every_process(code: int, name: str) -> list[int]:
  """Every process's `code`, in process order. A coordinator barrier first: a process may
  take longer than gloo's 30 s for its first collective to write its file."""
  if jax.process_count() == 1:
    return [code]
  _wait_for_every_process(name)
  return [int(c) for c in host_view(np.array([code], np.int32))]


def save_sharded_checkpoint(out_dir: Path, carry: Any, chunks: int) -> None:
  """Several processes: each writes its own agents' shards of the carry, nothing gathered,
  to `checkpoint.shards/<chunk>.tmp/process_<i>.msgpack` (with a SHA-256 and the code that
  wrote it, read back once synced), process 0 beside them `step.json` (the structure and
  the topology). Then every process says whether its write succeeded (a collective, which
  each one reaches whether it failed or not), and process 0 renames the folder to
  `<chunk>`, keeping the one before it. Collective.

  A write that fails in any process (a full disk) leaves the earlier chunks' folders as they
  were, and every process raises `CheckpointWriteError` with the same line, naming the
  process and the cause: the study stops on all of them together, none left waiting.
  """
  folder = Path(out_dir) / SHARDED_CHECKPOINT_DIR
  pending, me = folder / f"{chunks}.tmp", jax.process_index()
  leaves = jax.tree.leaves(carry)
  state = {"leaves": {str(i): _local_blocks(leaf) for i, leaf in enumerate(leaves)}}
  step = {"paths": _leaf_paths(carry), "chunks": chunks, "written_by": _writer(), **_topology()}
  files = [(_shard_file(pending, me), _sealed(state))]
  if me == 0:
    files.append((pending / STEP_FILE, json.dumps(step, indent=0).encode()))
  code, begun = 0, []
  try:
    pending.mkdir(parents=True, exist_ok=True)
    for path, data in files:
      begun.append(path.with_suffix(path.suffix + ".tmp"))
      _write_checked(begun[-1], data)
      os.replace(begun[-1], path)
  except OSError as error:
    code = error.errno or -1  # -1: it did not read back as written
    for tmp in begun:
      with contextlib.suppress(OSError):
        tmp.unlink(missing_ok=True)
  codes = _every_process(code, f"wrote chunk {chunks}")
  failed = [(process, c) for process, c in enumerate(codes) if c]
  if failed:
    if me == 0:
      shutil.rmtree(pending, ignore_errors=True)
    c = failed[0][1]
    reason = os.strerror(c) if c > 0 else "it did not read back as written"
    named = ", ".join(str(process) for process, _ in failed)
    who = "" if len(codes) == 1 else f"process{'es' if len(failed) > 1 else ''} {named}: "
    kept = f"the checkpoint after chunk {chunks - 1} is kept" if chunks > 1 else "none was kept"
    raise CheckpointWriteError(
      f"could not write the checkpoint after chunk {chunks} to {folder} ({who}{reason});"
      f" {kept}: free space (or fix the folder) and run the same command again on every"
      " process to resume"
    )
  if me == 0:
    final = folder / str(chunks)
    if final.exists():  # a chunk written again after a fall back from a damaged one
      shutil.rmtree(final)
    os.replace(pending, final)
    for old in _sharded_steps(out_dir)[:-2]:  # the latest chunk and the one before it
      shutil.rmtree(folder / str(old), ignore_errors=True)
    for stale in folder.glob("*.tmp"):  # chunks a killed run had begun (not the next one:
      if int(stale.name.split(".")[0]) <= chunks:  # the others may be writing it already)
        shutil.rmtree(stale, ignore_errors=True)


STEP_FILE = "step.json"  # in a chunk's folder: the structure, the topology, the writer
_SHARD_PROBLEMS = {1: "is missing", 2: "cannot be read", 3: "does not match its checksum"}


def _shard_problem(step: Path) -> tuple[int, dict | None]:
  """This process's file in a step: (0, its state), or (a `_SHARD_PROBLEMS` code, None)."""
  path = _shard_file(step, jax.process_index())
  if not path.is_file():
    return 1, None
  try:
    return 0, _read_checkpoint(path)
  except CorruptCheckpointError as error:
    return (3 if "checksum" in str(error) else 2), None


def _usable_sharded_step(out_dir: Path, template: Any) -> tuple[dict, dict]:
  """The latest complete step whose files are whole, as (its step.json, this process's
  state). Every process checks its own file and they agree by a collective, so all decide
  alike. A damaged latest step is named in one line and removed, and the previous one
  used; with none usable, one line says how to start over. A step of another topology or
  another study is refused (no fall back: the earlier one is of the same)."""
  folder = Path(out_dir) / SHARDED_CHECKPOINT_DIR
  steps, problems = _sharded_steps(out_dir), []
  for chosen in reversed(steps):
    step = folder / str(chosen)
    try:
      meta = json.loads((step / STEP_FILE).read_text())
    except (OSError, ValueError):  # every process reads the same file: the same decision
      problems.append(f"the checkpoint {step} is unusable ({STEP_FILE} cannot be read)")
      continue
    written = {k: meta.get(k) for k in ("processes", "devices")}
    if written != _topology():
      raise StudyMismatchError(
        f"the checkpoint in {out_dir} was written by {_topology_text(written)}; this run has"
        f" {_topology_text(_topology())}: run it on the same topology, or use another --out"
      )
    if meta.get("paths") != _leaf_paths(template):
      raise _misfit(out_dir, meta)
    code, state = _shard_problem(step)
    codes = _every_process(code, f"read chunk {chosen}")
    bad = next(((p, c) for p, c in enumerate(codes) if c), None)
    if bad is None:
      break
    name = _shard_file(step, bad[0]).name
    problems.append(f"the checkpoint {step} is unusable ({name} {_SHARD_PROBLEMS[bad[1]]})")
  else:
    raise StudyMismatchError(
      f"{' and '.join(problems) or f'no checkpoint in {out_dir}'}, and no usable earlier one"
      f" is kept: to start the study over, delete {folder}, or use another --out folder"
    )
  if problems:
    if is_primary():
      print(f"{'; '.join(problems)}; resuming from the previous one, {step} (chunk {chosen})",
            file=sys.stderr)  # fmt: skip
      for later in steps[steps.index(chosen) + 1 :]:  # so that the study can write them again
        shutil.rmtree(folder / str(later))
    if jax.process_count() > 1:
      _wait_for_every_process("removed the damaged checkpoints")
  return meta, state


def load_sharded_checkpoint(
  out_dir: Path, template: Any, sharding: NamedSharding
) -> tuple[Any, int]:
  """Restores the latest complete sharded checkpoint, each process its own agents' shards.
  A checkpoint of another study, or written by another topology, is refused with one line
  naming both (the agents' split over the devices would differ)."""
  meta, state = _usable_sharded_step(out_dir, template)
  leaves, treedef = jax.tree.flatten(template)
  stored = state["leaves"]
  if len(stored) != len(leaves):
    raise _misfit(out_dir, meta)

  def restore(i: int, leaf) -> jax.Array:
    blocks = stored[str(i)]

    def block(index):
      data = blocks.get(_block_key(index, leaf.shape))
      if data is None or data.dtype != np.dtype(leaf.dtype):
        raise _misfit(out_dir, meta)
      return data

    return jax.make_array_from_callback(leaf.shape, sharding, block)

  carry = [restore(i, leaf) for i, leaf in enumerate(leaves)]
  return jax.tree.unflatten(treedef, carry), int(meta["chunks"])


def _restore(out_dir: Path, family: Family, template: Any, sharding: NamedSharding):
  """The checkpoint in `out_dir` as a carry on the devices, and its chunk count."""
  if _sharded_steps(out_dir, ORBAX_CHECKPOINT_DIR) and not _sharded_steps(out_dir):
    raise StudyMismatchError(
      f"the checkpoint in {out_dir} is in orbax's format ({ORBAX_CHECKPOINT_DIR}), which"
      " only early tsoft_jax 0.5.0.dev0 checkouts wrote: resume it with the checkout that"
      f" wrote it (config.json names its commit), or delete {out_dir / ORBAX_CHECKPOINT_DIR}"
      " to start over"
    )
  sharded = bool(_sharded_steps(out_dir))
  if sharded != (jax.process_count() > 1):
    written = "several processes" if sharded else "one process"
    raise StudyMismatchError(
      f"the checkpoint in {out_dir} was written by {written}; this run has"
      f" {_topology_text(_topology())}: run it on the same topology, or use another --out"
    )
  if sharded:
    return load_sharded_checkpoint(out_dir, template, sharding)
  carry, chunks = load_checkpoint(out_dir, template, family.from_checkpoint)
  return jax.device_put(carry, sharding), chunks


def _save(out_dir: Path, family: Family, carry: Any, chunks: int) -> None:
  if jax.process_count() > 1:
    save_sharded_checkpoint(out_dir, carry, chunks)
  else:
    save_checkpoint(out_dir, family.to_checkpoint(carry), chunks)


# --- progress ---------------------------------------------------------------------------


def _format_seconds(seconds: float) -> str:
  seconds = max(0, int(seconds))
  return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


class Progress:
  """A one-line progress bar: share of the budget done, items, agent-steps/s, times.

  The time remaining extrapolates the slowest agent's progress, since the study ends with it
  (the mean share runs ahead when the agents' episodes lengthen at different times: at the
  paper's DoublePendulum budget the mean's estimate said 5 minutes with 45 to go).
  """

  def __init__(self, stream=sys.stderr, enabled: bool = True, unit: str = "episodes"):
    self.stream = stream
    self.enabled = enabled
    self.unit = unit
    self.start = time.perf_counter()
    self.tty = hasattr(stream, "isatty") and stream.isatty()

  def update(
    self,
    done: float,
    episodes: int,
    steps: int,
    start_done: float,
    start_steps: int,
    slowest: float | None = None,
    start_slowest: float | None = None,
  ) -> None:
    """`done`: the mean share of the agents' budgets done (0..1), now and at the start;
    `slowest`: the smallest agent's share, now and at the start (default: `done`'s);
    `episodes`: the count of `unit` the line shows."""
    if not self.enabled:
      return
    elapsed = time.perf_counter() - self.start
    rate = (steps - start_steps) / elapsed if elapsed > 0 else 0.0
    slowest = done if slowest is None else slowest
    start_slowest = start_done if start_slowest is None else start_slowest
    done_now = slowest - start_slowest
    remaining = elapsed / done_now * (1.0 - slowest) if done_now > 0 else float("nan")
    width = 30
    filled = int(width * min(1.0, done))
    bar = "#" * filled + "-" * (width - filled)
    eta = _format_seconds(remaining) if np.isfinite(remaining) else "?"
    line = (
      f"[{bar}] {100 * done:.0f}% | {episodes} {self.unit} | {rate:,.0f} agent-steps/s |"
      f" elapsed {_format_seconds(elapsed)} | remaining {eta}"
    )
    self.stream.write(("\r" + line) if self.tty else (line + "\n"))
    self.stream.flush()

  def close(self) -> None:
    if self.enabled and self.tty:
      self.stream.write("\n")


# --- the loop ---------------------------------------------------------------------------


def per_device(f: Callable, sharding: NamedSharding, n_args: int) -> Callable:
  """`f` run by each device on its own agents (`jax.shard_map` over the agent axis).

  The agents are independent, so a device needs no other device's values: a reduction over
  agents in a family's step (the actor-critic's "did any episode end", which decides whether
  the step computes fresh initial states) is taken over the device's own agents. Its outcome
  is selected per agent, so which devices compute fresh states changes no number. The
  program has no collective: on several processes no step waits for another (two processes
  on this 2-core machine: 4.2x the agent-steps/s of one partitioned program with gloo's
  all-reduce in every step, benchmarks/RESULTS.md), and two processes of one device give
  the bytes of one process with two (tests/test_distributed.py). Against XLA partitioning
  the whole program (the engine before 2026-12-20) the numbers on several devices are
  another float-rounding sample on MJX (bit for bit the same on the generalized backend's
  tiny study, and on one device always). Every argument and output has the agents on
  axis 0.
  """
  spec = sharding.spec
  # check_vma=False: the family's functions are written for one device's batch of agents
  # (a lax.cond on that batch's values), which shard_map's replication check cannot see.
  return jax.shard_map(
    f, mesh=sharding.mesh, in_specs=(spec,) * n_args, out_specs=spec, check_vma=False
  )


class Compiled(NamedTuple):
  sharding: NamedSharding
  carry: Any  # its shapes (`jax.ShapeDtypeStruct` leaves)
  init: Any
  run_chunk: Any
  # `() -> program`: traced, lowered and compiled (or loaded from the cache) at the first
  # call, since a launch that stops before the budget is done never evaluates. The
  # cart-pole's evaluation took 6 s of the 10 s that it and the learning chunk take to lower.
  evaluate: Callable[[], Any]


def compile_family(family: Family, inputs: Any) -> Compiled:
  """`family`'s functions compiled for inputs shaped like `inputs` (host arrays with the
  agents on axis 0), the agents sharded over the devices. Cached (`compiled_program`): a
  family compiles once per input shape, whatever the inputs' values (the seeds of a study
  part are traced, so every part shares one program)."""
  leaves, treedef = jax.tree.flatten(inputs)
  shapes = tuple((np.shape(x), np.asarray(x).dtype.str) for x in leaves)
  return compiled_program(family, treedef, shapes)


@functools.lru_cache(maxsize=8)
def compiled_program(family: Family, treedef: Any, shapes: tuple) -> Compiled:
  """The compile behind `compile_family`, cached by the family and the inputs' structure."""
  sharding = agent_sharding(shapes[0][0][0])
  placed = treedef.unflatten(
    [jax.ShapeDtypeStruct(shape, np.dtype(dtype), sharding=sharding) for shape, dtype in shapes]
  )
  jit = functools.partial(jax.jit, in_shardings=sharding, out_shardings=sharding)
  lowered = jit(per_device(family.init, sharding, 1)).lower(placed)
  # The carry's shapes from this trace: a family's carry may hold static objects (rejax's
  # optimisers) that another trace of `init` would build anew, and jit compares them.
  init, carry = lowered.compile(), lowered.out_info
  run_chunk = jit(per_device(family.run_chunk, sharding, 2), donate_argnums=0)
  run_chunk = run_chunk.lower(carry, placed).compile()
  evaluate = functools.cache(
    lambda: jit(per_device(family.evaluate, sharding, 2)).lower(carry, placed).compile()
  )
  return Compiled(sharding, carry, init, run_chunk, evaluate)


@contextlib.contextmanager
def _noting_signals(numbers: Sequence[int]):
  """Notes the signals in `numbers` that arrive while the block runs (in the list it
  yields) instead of their default action. Python runs a handler between bytecodes, so a
  signal that arrives during a chunk is seen when the chunk returns. Only the main thread
  sets handlers: in another thread the signals keep theirs and nothing is noted."""
  noted: list[int] = []
  if threading.current_thread() is not threading.main_thread():
    yield noted
    return
  previous = {n: signal.signal(n, lambda number, frame: noted.append(number)) for n in numbers}
  try:
    yield noted
  finally:
    for number, handler in previous.items():
      signal.signal(number, handler)


def _counts_and_stop(family: Family, carry: Any, noted: list[int]) -> tuple[Counts, int | None]:
  """The study's counts after a chunk, and the signal that stops it there (or None). With
  several processes both come from one collective: the signal is any process's, so every
  process stops after the same chunk."""
  signum = np.array([noted[0] if noted else 0], np.int32)  # this process's, gathered whole
  progress, signums = host_view((family.progress(carry), signum))
  return family.counts(progress), int(np.max(signums)) or None


def run(
  family: Family,
  inputs: Any,
  out_dir: Path,
  write_results: Callable[[Path, Any, Any], None],
  *,
  progress: bool = True,
  max_chunks: int | None = None,
) -> dict[str, Any]:
  """Runs (or resumes, from a checkpoint in `out_dir`) a prepared study to its end.

  The caller has written config.json (`prepare_out_dir`); a checkpoint in `out_dir` is
  resumed. Args: `inputs` are the agents' inputs (host arrays, agents on axis
  0); `write_results(out_dir, outputs, scores)` writes the finished study's files from the
  family's `outputs` and the scores, on the host, in process 0 (it is this study's, while
  the family may serve several, e.g. the seed parts of one study); `progress` prints a line
  to stderr after each chunk (process 0); `max_chunks` stops after this many chunks in this
  call (tests of resume), leaving the study resumable, unwritten.

  Returns a dict with "finished", "out_dir", and when finished "scores" (the evaluation)
  and "timing": this call's compile, wall and agent-steps/s, the chunks it ran, and the
  seconds its loop spent running chunks, writing checkpoints and bringing the progress
  counters to the host (`chunks_s`, `checkpoints_s`, `progress_s`).
  """
  out_dir = Path(out_dir)
  start = time.perf_counter()
  program = compile_family(family, inputs)
  compile_s = time.perf_counter() - start
  progress = progress and is_primary()  # the other processes print nothing but errors
  if progress:
    devices = len(program.sharding.mesh.devices.flat)
    n_agents = len(jax.tree.leaves(inputs)[0])
    processes = f" in {jax.process_count()} processes" if jax.process_count() > 1 else ""
    print(
      f"compiled the study in {compile_s:.1f} s"
      f" ({n_agents} agents on {devices} device{'s' if devices > 1 else ''}{processes})",
      file=sys.stderr,
    )
  if jax.process_count() > 1:
    _wait_for_every_process("compiled")
  placed = place_inputs(inputs, program.sharding)
  carry = program.init(placed)
  chunks = 0
  if has_checkpoint(out_dir):
    carry, chunks = _restore(out_dir, family, program.carry, program.sharding)
  counts = family.counts(host_view(family.progress(carry)))
  bar = Progress(enabled=progress, unit=family.unit)
  first, calls = counts, 0
  spent = {"chunks_s": 0.0, "checkpoints_s": 0.0, "progress_s": 0.0}  # where the loop's time goes
  looped = time.perf_counter()
  with _noting_signals((signal.SIGTERM,)) as signals:
    try:
      while not counts.finished and chunks < family.max_chunks:
        if max_chunks is not None and calls >= max_chunks:
          break
        tick = time.perf_counter()
        carry = jax.block_until_ready(program.run_chunk(carry, placed))
        calls += 1
        tock = time.perf_counter()
        _save(out_dir, family, carry, chunks + 1)
        chunks += 1  # after the save: an interruption names the checkpoint on disk
        saved = time.perf_counter()
        counts, signum = _counts_and_stop(family, carry, signals)
        spent["chunks_s"] += tock - tick
        spent["checkpoints_s"] += saved - tock
        spent["progress_s"] += time.perf_counter() - saved
        bar.update(
          counts.share, counts.items, counts.steps, first.share, first.steps,
          counts.slowest, first.slowest,
        )  # fmt: skip
        if not counts.finished and signum is not None:
          raise Preempted(signum, chunks, out_dir)  # preemption: the chunk is saved
    except CheckpointWriteError as error:
      bar.close()
      print(f"\nerror: {error.message}", file=sys.stderr)
      raise
    except (KeyboardInterrupt, Preempted) as stop:
      bar.close()
      if is_primary():
        cause = (
          f"stopped by {signal.Signals(stop.signum).name}"
          if isinstance(stop, Preempted)
          else "interrupted"
        )
        print(
          f"\n{cause}: the checkpoint after chunk {chunks} is in {out_dir}; run the same"
          " command again to resume",
          file=sys.stderr,
        )
      raise
  bar.close()
  if not counts.finished:
    return {"finished": False, "out_dir": str(out_dir)}
  loop_s = time.perf_counter() - looped
  compiling = time.perf_counter()
  evaluate = program.evaluate()
  compile_s += time.perf_counter() - compiling
  if jax.process_count() > 1:  # as before the first chunk: a process that compiled is behind
    _wait_for_every_process("compiled the evaluation")
  scores = host_view(evaluate(carry, placed))
  outputs = host_view(family.outputs(carry))
  timing = {
    "compile_s": round(compile_s, 1),
    "wall_s": round(time.perf_counter() - start, 1),
    "agent_steps_per_s": round((counts.steps - first.steps) / loop_s) if loop_s > 0 else None,
    "chunks": calls,
    **{name: round(seconds, 2) for name, seconds in spent.items()},
  }
  if is_primary():
    write_results(out_dir, outputs, scores)
    # The last checkpoint stays (leaf statistics read it); the one before is not needed.
    (out_dir / PREVIOUS_CHECKPOINT_FILE).unlink(missing_ok=True)
  return {"finished": True, "out_dir": str(out_dir), "scores": scores, "timing": timing}
