"""One writer per output folder (`engine.exclusive`): of launches that start together on a
folder with a stale lock, exactly one takes it; a holder's death frees it; a folder that
takes no file is one line."""

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Waits for the go file (so that the launches race after their imports), then holds the lock.
# The check of the holder's PID is slowed down, as on a loaded machine: it widens the window
# in which launches that each judged the lock stale would all take it (they did, before the
# lock was taken under a flock: two or more held it).
HOLD = """
import sys, time
from pathlib import Path
from experiments import engine
alive = engine._alive
engine._alive = lambda pid: time.sleep(0.3) or alive(pid)
go = Path(sys.argv[2])
while not go.exists():
    time.sleep(0.001)
try:
    with engine.exclusive(Path(sys.argv[1])):
        print("held", flush=True)
        time.sleep(float(sys.argv[3]))
except engine.StudyInUseError:
    print("refused", flush=True)
"""


def _launch(out: Path, go: Path, hold: float) -> subprocess.Popen:
  return subprocess.Popen(
    [sys.executable, "-c", HOLD, str(out), str(go), str(hold)],
    cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
  )  # fmt: skip


def _dead_pid() -> int:
  gone = subprocess.Popen([sys.executable, "-c", "pass"])
  gone.wait()
  return gone.pid


def test_of_launches_racing_for_a_stale_lock_exactly_one_takes_it(tmp_path):
  out = tmp_path / "study"
  out.mkdir()
  lock = out / ".lock"
  stale = {"host": socket.gethostname(), "pid": _dead_pid(), "started": "2026-12-21T10:00:00"}
  lock.write_text(json.dumps(stale))
  go = tmp_path / "go"
  launches = [_launch(out, go, hold=2.0) for _ in range(4)]
  time.sleep(4.0)  # their imports
  go.touch()
  results = [p.communicate(timeout=60) for p in launches]
  said = sorted(stdout.strip() for stdout, _ in results)
  assert said == ["held", "refused", "refused", "refused"], results
  takeovers = [err for _, err in results if "taking over the lock" in err]
  assert len(takeovers) == 1 and f"PID {stale['pid']}" in takeovers[0]
  assert not lock.exists()  # released by its holder


def test_a_killed_holder_leaves_a_lock_the_next_launch_takes_over(tmp_path):
  out = tmp_path / "study"
  go = tmp_path / "go"
  go.touch()
  holder = _launch(out, go, hold=60.0)
  assert holder.stdout.readline().strip() == "held"
  second = _launch(out, go, hold=0.0)
  assert second.communicate(timeout=60)[0].strip() == "refused"  # the holder is alive
  os.kill(holder.pid, signal.SIGKILL)
  holder.wait()
  assert json.loads((out / ".lock").read_text())["pid"] == holder.pid  # left behind
  third = _launch(out, go, hold=0.0)
  stdout, stderr = third.communicate(timeout=60)
  assert stdout.strip() == "held", stderr
  assert f"its holder, PID {holder.pid}" in stderr and "is gone from this host" in stderr


def test_a_folder_that_cannot_be_written_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
  """An output folder that exists but takes no file: a read-only tmpfs where this process
  may mount one, else EROFS injected at the lock's open. One line, exit 2, before anything
  compiles."""
  from experiments import __main__ as cli
  from experiments import engine

  folder = tmp_path / "read-only"
  folder.mkdir()
  mount = ["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(folder)]
  mounted = subprocess.run(mount, capture_output=True).returncode == 0
  if not mounted:
    real_open = os.open

    def read_only_open(path, flags, *args):
      if str(path).startswith(str(folder)):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))
      return real_open(path, flags, *args)

    monkeypatch.setattr(engine.os, "open", read_only_open)
  try:
    argv = ["run", "--task", "swingup", "--episodes", "2", "--quiet", "--out", str(folder)]
    assert cli.main(argv) == 2
    assert capsys.readouterr().err.strip() == (
      f"error: cannot write in the output folder {folder}: Read-only file system"
    )
  finally:
    if mounted:
      subprocess.run(["umount", "-l", str(folder)], capture_output=True)
