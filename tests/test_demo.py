"""The demo's conclusion is derived from its numbers."""

from tsoft_jax import demo


def test_demo_conclusion_follows_the_numbers():
  with_jump = demo.simulate(steps=demo.JUMP_AT + 8)
  text = demo.conclusion(with_jump)
  assert "t-soft rejected the outlier" in text
  assert with_jump[demo.JUMP_AT]["tsoft"] < with_jump[demo.JUMP_AT]["soft"] / 2
  no_jump = demo.simulate(jump=0.0, steps=demo.JUMP_AT + 3)
  assert "no outlier to reject" in demo.conclusion(no_jump)
