"""Offscreen pictures of the arm: frames follow the state, strips and mp4 files are written."""

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the arm extra (mujoco) is not installed")
pytest.importorskip("imageio_ffmpeg", reason="the arm extra (imageio-ffmpeg) is not installed")

from npbrs.domains.arm import ArmDomain  # noqa: E402
from npbrs.domains.render import ArmRenderer, read_mp4, rendering_available, skill_strip, write_mp4  # noqa: E402

pytestmark = pytest.mark.skipif(rendering_available() is not None, reason=str(rendering_available()))


@pytest.fixture(scope="module")
def arm():
    return ArmDomain()


def test_frames_follow_the_arm_and_carry_the_object(arm):
    renderer = ArmRenderer(arm, width=96, height=72)
    try:
        path, _, skills = arm.demonstrate(np.random.default_rng(0))
        states = arm.to_state(path)
        renderer.set_state(states[0])
        first = renderer.frame()
        assert first.shape == (72, 96, 3) and first.dtype == np.uint8
        renderer.set_state(states[0])
        assert np.array_equal(renderer.frame(), first)  # deterministic
        grasp = int(np.flatnonzero(skills == arm.skill_index("C"))[0])  # the first step carrying A to C
        for t in range(1, grasp + 1):
            renderer.set_state(states[t])
            renderer.gripper_event(states[t - 1][7], states[t][7])
        assert renderer.held is not None and renderer.objects[renderer.held[0]].name == "object_A"
        assert not np.array_equal(renderer.frame(), first)
    finally:
        renderer.close()


def test_mp4_and_strip_are_written(arm, tmp_path):
    path, _, skills = arm.demonstrate(np.random.default_rng(1))
    renderer = ArmRenderer(arm, width=64, height=48)
    try:
        frames = (f for _, f in renderer.render_path(path[:6], substeps=10, frames_per_step=2))
        count = write_mp4(frames, tmp_path / "demo.mp4", fps=10)
    finally:
        renderer.close()
    assert count == 1 + 5 * 2
    decoded = read_mp4(tmp_path / "demo.mp4")
    assert decoded.shape == (count, 48, 64, 3)
    assert np.abs(decoded[-1].astype(int) - decoded[0].astype(int)).mean() > 1  # the arm moved
    segments = skill_strip(arm, path[:30], skills[:29], tmp_path / "strip.png", columns=3)
    assert [s for s, _, _ in segments] == [skills[0], *skills[1:29][np.diff(skills[:29]) != 0]]
    assert (tmp_path / "strip.png").stat().st_size > 1000
