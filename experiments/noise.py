"""Known third-party noise, silenced in this one place (and only this noise).

A study's first lines were messages a user can do nothing about:

- `Failed to import warp` and `Failed to import mujoco_warp`, printed by MuJoCo-MJX when it
  looks for its optional GPU backend (Warp), which nothing here uses;
- Brax's `UserWarning` that Brax is not actively maintained (once per environment built);
- MuJoCo's warning that Brax's `half_cheetah.xml` uses the deprecated `settotalmass`
  attribute (the model is Brax's, not ours to change);
- JAX's `UserWarning` that int64 is truncated to int32, once per DQN run: rejax's replay
  buffer casts its action rows to gymnax's discrete action dtype, int64, and JAX without
  x64 stores int32 (the actions are 0 to n - 1).

`silence()` hides exactly these — each matched by its text — and lets every other print,
warning and MuJoCo warning through (MuJoCo's go to stderr as `WARNING: ...`, as MuJoCo
prints them). The command lines call it before the first physics import; a library user
who imports `experiments` modules keeps the third-party defaults.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
import warnings

KNOWN_PRINTS = (re.compile(r"Failed to import (mujoco_)?warp: No module named 'warp'"),)
KNOWN_WARNINGS = (
  (UserWarning, r"Brax System, piplines and environments are not actively being maintained"),
  (UserWarning, r"Explicitly requested dtype int64 requested in astype is not available"),
)
KNOWN_MUJOCO_WARNINGS = (re.compile(r"compiler attribute 'settotalmass' is deprecated"),)


def silence() -> None:
  """Hides the known noise above for the rest of the process; idempotent."""
  ignore_known_warnings()
  import mujoco

  mujoco.set_mju_user_warning(mujoco_warning)
  with filtered_stdout():
    # MJX prints the Warp lines on its first import; later imports print nothing.
    import mujoco.mjx


def ignore_known_warnings() -> None:
  """Adds a filter that ignores each known Python warning (by its text and category)."""
  for category, message in KNOWN_WARNINGS:
    warnings.filterwarnings("ignore", message=message, category=category)


def mujoco_warning(message: str) -> None:
  """MuJoCo's warning callback: the known ones are dropped, the rest printed to stderr."""
  if not any(pattern.search(message) for pattern in KNOWN_MUJOCO_WARNINGS):
    print(f"WARNING: {message}", file=sys.stderr)


@contextlib.contextmanager
def filtered_stdout():
  """Runs the block with stdout captured, then prints every line but the known ones."""
  buffer = io.StringIO()
  try:
    with contextlib.redirect_stdout(buffer):
      yield
  finally:
    for line in buffer.getvalue().splitlines(keepends=True):
      if not any(pattern.search(line) for pattern in KNOWN_PRINTS):
        sys.stdout.write(line)
