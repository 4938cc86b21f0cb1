"""An incompatible MuJoCo/Brax pair fails at start-up with one line, not a traceback."""

import pytest

from experiments import __main__ as cli
from experiments import compat

# What pip resolved on 2026-12-16 without the lock: the pair that broke every Brax pipeline.
BROKEN = {"mujoco": "4.1.0", "mujoco-core": "4.1.0", "mujoco-mjx": "4.1.0", "brax": "0.14.2"}


def _geom_solmix_removed():
  raise AttributeError("'mujoco._structs.MjModel' object has no attribute 'geom_solmix'")


@pytest.fixture
def broken_physics(monkeypatch):
  """The installed pair behaves as MuJoCo 4.1 with brax 0.14.2 does."""
  compat.check_physics.cache_clear()
  monkeypatch.setattr(compat, "_load_probe", _geom_solmix_removed)
  monkeypatch.setattr(compat, "installed_versions", lambda: dict(BROKEN))
  yield
  compat.check_physics.cache_clear()


def test_the_installed_pair_works():
  compat.check_physics.cache_clear()
  compat.check_physics()  # the probe itself, on what the lock installs
  versions = compat.installed_versions()
  assert versions["brax"] and versions["mujoco"]


def test_a_broken_pair_is_one_line_naming_installed_and_supported(broken_physics):
  with pytest.raises(compat.UnsupportedPhysicsError) as info:
    compat.check_physics()
  message = str(info.value)
  assert "\n" not in message
  assert message.startswith(
    "installed mujoco 4.1.0, mujoco-core 4.1.0, mujoco-mjx 4.1.0, brax 0.14.2 do not work"
  )
  assert "no attribute 'geom_solmix'" in message
  assert f"supported: {compat.SUPPORTED}" in message and "-c constraints.txt" in message


def test_missing_physics_packages_say_so(monkeypatch):
  compat.check_physics.cache_clear()

  def missing():
    raise ModuleNotFoundError("No module named 'brax'")

  monkeypatch.setattr(compat, "_load_probe", missing)
  with pytest.raises(compat.UnsupportedPhysicsError, match=r"missing .*No module named 'brax'"):
    compat.check_physics()
  compat.check_physics.cache_clear()


def test_the_cli_prints_the_line_and_exits_2(broken_physics, tmp_path, capsys):
  argv = ["run", "--task", "ant", "--episodes", "1", "--out", str(tmp_path / "x"), "--quiet"]
  assert cli.main(argv) == 2
  err = capsys.readouterr().err
  assert err.count("\n") == 1 and err.startswith("error: installed mujoco 4.1.0")
  assert not (tmp_path / "x").exists()  # nothing was started


def test_scripts_exit_2_with_the_line(broken_physics, capsys):
  with pytest.raises(SystemExit) as info:
    compat.exit_if_unsupported()
  assert info.value.code == 2
  err = capsys.readouterr().err
  assert err.count("\n") == 1 and "geom_solmix" in err


def test_make_env_checks_before_building(broken_physics):
  from experiments.envs import make_env

  with pytest.raises(compat.UnsupportedPhysicsError, match="geom_solmix"):
    make_env("ant")
