"""``python -m torchdyn_arm.precompile`` builds packages once; a second run loads them."""

import pytest

from torchdyn_arm import precompile


def test_unknown_target_and_compiling_off_are_clear_errors(monkeypatch):
    with pytest.raises(ValueError, match=r"targets must be among .*'pendulum'.*got \['arm'\]"):
        precompile.precompile(["arm"])
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "0")
    with pytest.raises(ValueError, match="compiling is off"):
        precompile.precompile(["env"])
    with pytest.raises(SystemExit):
        precompile.main(["env"])


def test_list_names_every_target(capsys):
    precompile.main(["--list"])
    out = capsys.readouterr().out
    assert all(f"{name}:" in out for name in precompile.TARGETS)


@pytest.mark.slow
def test_a_second_run_builds_nothing(monkeypatch):
    monkeypatch.setenv("TORCHDYN_ARM_COMPILE", "1")
    precompile.precompile(["env"], log=None)  # builds what is missing (the env tests build the same packages)
    seconds, built = precompile.precompile(["env"], log=None)["env"]
    assert built == 0
