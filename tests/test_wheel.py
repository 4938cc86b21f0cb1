"""The wheel is the library alone, licensed and typed, and its demo runs from a clean venv.

Builds the wheel (`pip wheel --no-deps .`, the build backend pinned by constraints.txt),
installs it with its core dependencies only (through the lock) into a fresh virtual
environment, and runs `python -m tsoft_jax.demo` there, outside the checkout. About a minute
with pip's cache warm (CI's install fills it); it needs the package registry, as every
install here does.
"""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import tsoft_jax

ROOT = Path(__file__).resolve().parent.parent
CONSTRAINTS = ROOT / "constraints.txt"


def _run(args, **kwargs):
  out = subprocess.run(args, capture_output=True, text=True, timeout=600, **kwargs)
  if out.returncode != 0:
    pytest.fail(f"{' '.join(map(str, args))} failed:\n{out.stdout[-2000:]}\n{out.stderr[-3000:]}")
  return out


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
  dist = tmp_path_factory.mktemp("dist")
  env = dict(os.environ, PIP_CONSTRAINT=str(CONSTRAINTS), PIP_DISABLE_PIP_VERSION_CHECK="1")
  # A copy of the tracked files only: a build from the work tree would pick up build/ and
  # *.egg-info left by an earlier build.
  src = tmp_path_factory.mktemp("src")
  if not (ROOT / ".git").exists():
    pytest.skip("needs a git checkout (the wheel is built from the tracked files)")
  files = _run(["git", "ls-files", "-z"], cwd=ROOT).stdout.split("\0")
  for name in filter(None, files):
    if (ROOT / name).is_file():
      (src / name).parent.mkdir(parents=True, exist_ok=True)
      (src / name).write_bytes((ROOT / name).read_bytes())
  _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(src)],
       env=env)  # fmt: skip
  (path,) = dist.glob("tsoft_jax-*.whl")
  return path


def test_the_wheel_holds_the_library_alone_with_licence_and_types(wheel):
  assert wheel.name == f"tsoft_jax-{tsoft_jax.__version__}-py3-none-any.whl"
  names = zipfile.ZipFile(wheel).namelist()
  dist_info = f"tsoft_jax-{tsoft_jax.__version__}.dist-info/"
  tops = {name.split("/")[0] for name in names}
  assert tops == {"tsoft_jax", dist_info.rstrip("/")}, tops
  assert "tsoft_jax/py.typed" in names
  modules = {n for n in names if n.startswith("tsoft_jax/") and n.endswith(".py")}
  expected = {f"tsoft_jax/{p.name}" for p in (ROOT / "tsoft_jax").glob("*.py")}
  assert modules == expected
  licence = zipfile.ZipFile(wheel).read(dist_info + "licenses/LICENSE").decode()
  assert "Apache License" in licence and "Version 2.0, January 2004" in licence
  metadata = zipfile.ZipFile(wheel).read(dist_info + "METADATA").decode()
  assert "License-Expression: Apache-2.0" in metadata
  requires = [line for line in metadata.splitlines() if line.startswith("Requires-Dist:")]
  core = [line for line in requires if "extra ==" not in line]
  assert sorted(line.split()[1].split(">")[0] for line in core) == ["chex", "jax", "optax"]


def test_the_wheel_alone_runs_its_demo_in_a_fresh_venv(wheel, tmp_path):
  venv = tmp_path / "venv"
  _run([sys.executable, "-m", "venv", str(venv)])
  python = venv / "bin" / "python"
  env = dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1")
  env.pop("PYTHONPATH", None)
  _run([python, "-m", "pip", "install", "-q", str(wheel), "-c", str(CONSTRAINTS)], env=env)
  # Outside the checkout, so nothing but the installed wheel can be imported.
  demo = _run([python, "-m", "tsoft_jax.demo"], cwd=tmp_path, env=env)
  assert "t-soft" in demo.stdout
  probe = _run(
    [python, "-c", "import importlib.util as u, tsoft_jax; "
     "print(tsoft_jax.__version__, u.find_spec('experiments') is None, "
     "u.find_spec('flax') is None)"],
    cwd=tmp_path, env=env,
  )  # fmt: skip
  assert probe.stdout.split() == [tsoft_jax.__version__, "True", "True"]
