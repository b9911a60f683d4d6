"""The demo target (`make demo`) runs end to end and writes its images."""

from torchdyn_arm import demo


def test_demo_writes_images_and_reports_energy_errors(tmp_path):
    out = demo.main(["--steps", "40", "--out", str(tmp_path)])
    assert (tmp_path / "demo.png").stat().st_size > 0 and (tmp_path / "frame.png").stat().st_size > 0
    assert set(out) and all(0.0 <= v < 0.05 for v in out.values()), out
