"""The demo target (`make demo`) runs end to end and writes its images."""

from torchdyn_arm import demo


def test_demo_writes_images_and_shows_bounded_against_drifting_energy(tmp_path):
    out = demo.main(["--steps", "1000", "--out", str(tmp_path)])  # 200 s at dt = 0.2 s
    assert (tmp_path / "demo.png").stat().st_size > 0 and (tmp_path / "frame.png").stat().st_size > 0
    # the DEL error stays within a few percent; RK4's has drifted past it
    assert out["variational (DEL)"] < 0.05 < out["RK4"], out
