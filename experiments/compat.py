"""Does the installed MuJoCo work with the installed Brax? One line if not, at start-up.

Brax builds every system from MJCF through `brax.io.mjcf`, which reads fields of MuJoCo's
`MjModel`. When MuJoCo drops a field that Brax reads, nothing fails at import: the first
environment on a Brax pipeline dies deep inside Brax (MuJoCo 4.1 removed
`MjModel.geom_solmix`, which brax 0.14.2 reads: `AttributeError: ... no attribute
'geom_solmix'`). `check_physics()` builds and validates a one-body system through the same
path once, and turns such a failure into one `UnsupportedPhysicsError` line that names
what is installed and what is supported.

The CLI, the physics benchmarks and the test session call it before anything else
(`exit_if_unsupported` for scripts: the line, then exit status 2).
"""

from __future__ import annotations

import functools
import sys
from importlib import metadata

# What the tests and the committed results ran with (constraints.txt pins them; pyproject
# caps mujoco and mujoco-mjx below 4.1 for the removal above).
SUPPORTED = (
  "mujoco >=3.3,<4.1 and mujoco-mjx <4.1 with brax 0.14.2 (tested: mujoco 4.0.1, mujoco-mjx 3.17.0)"
)
FIX = 'pip install -e ".[experiments]" -c constraints.txt'

# The smallest model that goes through brax.io.mjcf's reading of MjModel's fields.
_PROBE_XML = """
<mujoco>
  <worldbody>
    <body><joint type="hinge"/><geom type="sphere" size="0.1" mass="1"/></body>
  </worldbody>
</mujoco>
"""


class UnsupportedPhysicsError(RuntimeError):
  """The installed MuJoCo, mujoco-mjx and Brax do not work together."""


PHYSICS_PACKAGES = ("mujoco", "mujoco-core", "mujoco-mjx", "brax")


def installed_versions(names: tuple[str, ...] = PHYSICS_PACKAGES) -> dict[str, str | None]:
  """The installed versions of `names` (default: the physics packages; None: not installed)."""
  versions = {}
  for name in names:
    try:
      versions[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
      versions[name] = None
  return versions


def _load_probe() -> None:
  from brax.io import mjcf

  # loads() reads the model; validate_model() is what the spring, generalized and
  # positional pipelines run on it (where brax 0.14.2 reads geom_solmix).
  mjcf.validate_model(mjcf.loads(_PROBE_XML).mj_model)


def describe(versions: dict[str, str | None]) -> str:
  """'mujoco 4.1.0, mujoco-mjx 4.1.0, brax 0.14.2' (the packages that are installed)."""
  return ", ".join(f"{name} {v}" for name, v in versions.items() if v is not None)


@functools.cache
def check_physics() -> None:
  """Raises `UnsupportedPhysicsError` (one line) if Brax cannot build a MuJoCo system.

  Cached: the probe (a one-body MJCF through `brax.io.mjcf`, well under a second) runs once
  per process.
  """
  try:
    _load_probe()
  except ImportError as error:
    raise UnsupportedPhysicsError(
      f"the physics packages are missing ({error}); supported: {SUPPORTED}; install: {FIX}"
    ) from None
  except Exception as error:  # whatever Brax trips over inside MuJoCo
    reason = " ".join(f"{type(error).__name__}: {error}".split())
    raise UnsupportedPhysicsError(
      f"installed {describe(installed_versions())} do not work together (Brax failed to "
      f"build a MuJoCo model: {reason}); supported: {SUPPORTED}; install: {FIX}"
    ) from None


def exit_if_unsupported() -> None:
  """For scripts: print the one line of `check_physics` to stderr and exit with status 2."""
  try:
    check_physics()
  except UnsupportedPhysicsError as error:
    print(f"error: {error}", file=sys.stderr)
    raise SystemExit(2) from None
