"""Offscreen pictures of the arm domains with MuJoCo: frames, a strip of one frame per skill, and mp4 videos.

Rendering needs an OpenGL context without a display: this module sets ``MUJOCO_GL=egl`` (Mesa's software
EGL) unless the environment chose a backend already, before MuJoCo is imported. :func:`rendering_available`
says whether a context can be made (the tests skip the pictures when it cannot).

The arm's motion between lattice states is simulated: each action's target angles go to MuJoCo's position
actuators (with gravity compensation) and :func:`mujoco.mj_step` runs ``substeps`` physics steps, so a video
shows the arm moving rather than jumping. The objects are display only (they play no part in the states or
rewards): a movable object is grasped when the gripper closes fully with the tool within ``grasp_radius`` of
its grasp point, then moves rigidly with the tool, and is set upright back on the table where the gripper
opens.
"""

from __future__ import annotations

import functools
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from npbrs.errors import ConfigError  # noqa: E402

__all__ = ["ArmRenderer", "read_mp4", "rendering_available", "skill_strip", "write_mp4"]

#: colours of skills in strips (matplotlib's tab10)
SKILL_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                 "#bcbd22", "#17becf")


@functools.cache
def rendering_available() -> str | None:
    """None when an offscreen MuJoCo context works here, else the reason it does not."""
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
        with mujoco.Renderer(model, 16, 16) as renderer:
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
    except Exception as err:  # any failure to make a GL context means: no pictures on this machine
        return f"no offscreen OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {err}"
    return None


def _quat_of_matrix(matrix: np.ndarray) -> np.ndarray:
    import mujoco

    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(matrix).ravel())
    return quat


class ArmRenderer:
    """Renders an arm domain's scene (its ``scene()``: objects and table) from the camera ``front``.

    Parameters
    ----------
    domain : LatticeArm
    width, height : int
        Image size in pixels.
    grasp_radius : float
        How near (metres) the tool must be to an object's grasp point for a full close to pick it up.
    shadows : bool
        Shadows and reflections (about 4x slower in software rendering).
    """

    def __init__(self, domain, width: int = 480, height: int = 360, grasp_radius: float = 0.08,
                 shadows: bool = False):
        import mujoco

        from npbrs.domains.arm_model import mujoco_model

        reason = rendering_available()
        if reason is not None:
            raise ConfigError(f"cannot render the {domain.name} scene: {reason}")
        self._mj = mujoco
        self.domain = domain
        self.objects, table = domain.scene()
        self.model, self.data = mujoco_model(domain.kin, self.objects, table=table)
        self.renderer = mujoco.Renderer(self.model, height, width)
        self.grasp_radius = float(grasp_radius)
        self.shadows = bool(shadows)
        self._movable = [o for o in self.objects if o.movable]
        self._mocap = [self.model.body(o.name).mocapid[0] for o in self._movable]
        self._tool = self.model.site("tool").id
        self.reset()

    def close(self) -> None:
        self.renderer.close()

    def reset(self) -> None:
        """Objects back at their places, nothing held."""
        for obj, mocap in zip(self._movable, self._mocap):
            self.data.mocap_pos[mocap] = obj.position
            self.data.mocap_quat[mocap] = (1.0, 0.0, 0.0, 0.0)
        self.held = None  # (index, position in the tool frame, rotation in the tool frame)

    def _tool_pose(self):
        return self.data.site_xpos[self._tool].copy(), self.data.site_xmat[self._tool].reshape(3, 3).copy()

    def set_state(self, state: np.ndarray, *, hold: bool = True) -> None:
        """Put the arm in a continuous state (8,) kinematically (qpos, then mj_forward)."""
        q, closed = np.asarray(state[:7]), float(state[7])
        self.data.qpos[:7] = q
        self.data.qpos[7:9] = (1.0 - closed) * self.domain.kin.finger_travel
        self.data.qvel[:] = 0.0
        self.data.ctrl[:7] = q
        self.data.ctrl[7] = self.data.qpos[7]
        self._mj.mj_forward(self.model, self.data)
        if hold:
            self._carry()

    def _grasp_point(self, index: int) -> np.ndarray:
        obj = self._movable[index]
        lift = obj.size[1] if obj.shape == "cylinder" else obj.size[-1]
        return self.data.mocap_pos[self._mocap[index]] + (0.0, 0.0, lift)

    def gripper_event(self, closed_before: float, closed_after: float) -> None:
        """Grasp on a full close near an object; release (set the object upright on the table) on opening."""
        tool_pos, tool_rot = self._tool_pose()
        if self.held is None and closed_after >= 1.0 > closed_before:
            dists = [np.linalg.norm(self._grasp_point(i) - tool_pos) for i in range(len(self._movable))]
            if dists and min(dists) <= self.grasp_radius:
                i = int(np.argmin(dists))
                pos = self.data.mocap_pos[self._mocap[i]].copy()
                rot = np.eye(3)
                self.held = (i, tool_rot.T @ (pos - tool_pos), tool_rot.T @ rot)
        elif self.held is not None and closed_after < closed_before:
            i = self.held[0]
            pos = self.data.mocap_pos[self._mocap[i]].copy()
            pos[2] = self._movable[i].position[2]
            self.data.mocap_pos[self._mocap[i]] = pos
            self.data.mocap_quat[self._mocap[i]] = (1.0, 0.0, 0.0, 0.0)
            self.held = None
            self._mj.mj_forward(self.model, self.data)

    def _carry(self) -> None:
        if self.held is None:
            return
        i, offset, rot = self.held
        tool_pos, tool_rot = self._tool_pose()
        self.data.mocap_pos[self._mocap[i]] = tool_pos + tool_rot @ offset
        self.data.mocap_quat[self._mocap[i]] = _quat_of_matrix(tool_rot @ rot)
        self._mj.mj_forward(self.model, self.data)

    def frame(self) -> np.ndarray:
        """The current image, (height, width, 3) uint8."""
        mujoco = self._mj
        self.renderer.update_scene(self.data, camera="front")
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.shadows
        return self.renderer.render().copy()

    def render_path(self, lattice: np.ndarray, *, substeps: int = 50, frames_per_step: int = 2):
        """Frames of a lattice path (T + 1, 8), simulating the motion between successive states.

        Yields ``(t, frame)``: the starting frame (t = 0), then ``frames_per_step`` frames while MuJoCo
        tracks each action's target for ``substeps`` physics steps (t = the step's index + 1)."""
        if substeps < 1 or frames_per_step < 1 or frames_per_step > substeps:
            raise ConfigError("substeps and frames_per_step must be >= 1 with frames_per_step <= substeps")
        states = self.domain.to_state(np.asarray(lattice))
        self.reset()
        self.set_state(states[0])
        yield 0, self.frame()
        every = substeps // frames_per_step
        for t in range(1, len(states)):
            target = states[t]
            self.data.ctrl[:7] = target[:7]
            self.data.ctrl[7] = (1.0 - target[7]) * self.domain.kin.finger_travel
            for sub in range(1, substeps + 1):
                self._mj.mj_step(self.model, self.data)
                self._carry()
                if sub % every == 0 and sub // every <= frames_per_step:
                    if sub == every * frames_per_step:
                        self.set_state(target)  # end each step exactly on the lattice state
                        self.gripper_event(states[t - 1][7], target[7])
                    yield t, self.frame()


def _ffmpeg() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def write_mp4(frames, path, fps: int = 20) -> int:
    """Write frames (an iterable of (H, W, 3) uint8 arrays, H and W even) to an H.264 mp4 with the ffmpeg of
    imageio-ffmpeg; returns the frame count. (ffmpeg is started with a plain ``subprocess.Popen``, which
    does not fork the Python process, so it is safe beside JAX's threads.)"""
    import subprocess

    process = None
    count = 0
    try:
        for frame in frames:
            if process is None:
                height, width = frame.shape[:2]
                process = subprocess.Popen(
                    [_ffmpeg(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
                     "-s", f"{width}x{height}", "-r", str(int(fps)), "-i", "-", "-an", "-c:v", "libx264",
                     "-pix_fmt", "yuv420p", str(path)],
                    stdin=subprocess.PIPE, stderr=subprocess.PIPE)
            process.stdin.write(np.ascontiguousarray(frame, dtype=np.uint8).tobytes())
            count += 1
    finally:
        if process is not None:
            _, err = process.communicate()
            if process.returncode != 0:
                raise ConfigError(f"ffmpeg could not write {path}: {err.decode(errors='replace').strip()}")
    return count


def read_mp4(path) -> np.ndarray:
    """The frames of a video (F, H, W, 3) uint8, decoded by ffmpeg (to check what :func:`write_mp4` wrote)."""
    import re
    import subprocess

    done = subprocess.run([_ffmpeg(), "-i", str(path), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                          capture_output=True, check=False)
    match = re.search(rb"Stream .*Video: .*?, (\d+)x(\d+)", done.stderr)
    if done.returncode != 0 or match is None:
        raise ConfigError(f"ffmpeg could not read {path}: {done.stderr.decode(errors='replace')[-300:]}")
    width, height = int(match.group(1)), int(match.group(2))
    return np.frombuffer(done.stdout, dtype=np.uint8).reshape(-1, height, width, 3)


def skill_strip(domain, lattice: np.ndarray, skills: np.ndarray, path, *, names=None, columns: int = 4,
                title: str | None = None, renderer: ArmRenderer | None = None) -> list[tuple[int, int, int]]:
    """One rendered frame per segment of a labelled path (as the thesis's Figure 5.4), saved as a PNG.

    Each panel shows the state in which a segment ends, framed in its skill's colour and titled with the
    skill's name and steps. ``lattice`` is (T + 1, 8), ``skills`` (T,) of skill indices; ``names`` maps
    indices to names (default: the domain's true skills). Returns the segments ``(skill, start, end)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    skills = np.asarray(skills)
    names = domain.skill_names if names is None else names
    starts = np.r_[0, np.flatnonzero(np.diff(skills)) + 1]
    ends = np.r_[starts[1:], len(skills)]
    segments = [(int(skills[s]), int(s), int(e)) for s, e in zip(starts, ends)]
    own = renderer is None
    renderer = ArmRenderer(domain, shadows=True) if own else renderer
    frames = {}
    try:
        renderer.reset()
        states = domain.to_state(np.asarray(lattice))
        renderer.set_state(states[0])
        wanted = {end for _, _, end in segments}
        for t in range(1, len(states)):
            renderer.set_state(states[t])
            renderer.gripper_event(states[t - 1][7], states[t][7])
            if t in wanted:
                frames[t] = renderer.frame()
    finally:
        if own:
            renderer.close()
    rows = -(-len(segments) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(3.2 * columns, 2.6 * rows + (0.4 if title else 0)),
                             squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for n, (k, start, end) in enumerate(segments):
        ax = axes.ravel()[n]
        ax.imshow(frames[end])
        colour = SKILL_COLOURS[k % len(SKILL_COLOURS)]
        ax.axis("on")
        ax.set_xticks([])
        ax.set_yticks([])
        for spine in ax.spines.values():
            spine.set_edgecolor(colour)
            spine.set_linewidth(5)
        ax.set_title(f"({chr(97 + n)}) skill {names[k]}, steps {start}-{end}", fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return segments
