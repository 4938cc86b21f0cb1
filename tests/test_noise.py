"""The command lines hide the known third-party noise, and nothing else."""

import subprocess
import sys
import warnings
from pathlib import Path

from experiments import noise

ROOT = Path(__file__).resolve().parent.parent


def test_a_fresh_process_builds_brax_tasks_without_the_known_messages():
  # What `python -m experiments run` does first: silence, then the physics check and Brax's
  # HalfCheetah (whose MJCF has the deprecated settotalmass), in a process of its own.
  code = (
    "from experiments import noise; noise.silence();"
    "from experiments import compat; compat.check_physics();"
    "import brax.envs; brax.envs.get_environment('halfcheetah', backend='spring')"
  )
  done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
  assert done.returncode == 0, done.stderr
  for text in ("warp", "not actively being maintained", "settotalmass"):
    assert text not in done.stdout + done.stderr, text


def test_only_the_known_noise_is_hidden(capsys):
  with noise.filtered_stdout():
    print("Failed to import warp: No module named 'warp'")
    print("Failed to import mujoco_warp: No module named 'warp'")
    print("a line of the user's")
  noise.mujoco_warning("compiler attribute 'settotalmass' is deprecated and will be removed")
  noise.mujoco_warning("Nan, Inf or huge value in QACC at DOF 0")
  captured = capsys.readouterr()
  assert captured.out == "a line of the user's\n"
  assert captured.err == "WARNING: Nan, Inf or huge value in QACC at DOF 0\n"
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    noise.ignore_known_warnings()
    brax = "Brax System, piplines and environments are not actively being maintained. Please"
    warnings.warn(brax, UserWarning, stacklevel=1)
    int64 = "Explicitly requested dtype int64 requested in astype is not available, and will be"
    warnings.warn(int64 + " truncated to dtype int32.", UserWarning, stacklevel=1)
    warnings.warn("another warning", UserWarning, stacklevel=1)
  assert [str(w.message) for w in caught] == ["another warning"]
