"""The viser viewer: geometry helpers against closed forms, run-record checks, replay frames, GUI
controls, the live hook (pause / step hold the real closed loop) and a real headless browser."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from planner.cli import main

pytest.importorskip("viser")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def run_record(tmp_path_factory, scenes_dir):
    """A real run record of the planner (integrator, gate off: planner/safety/certify.py is issue 3)."""
    out = tmp_path_factory.mktemp("run") / "RUN"
    argv = ["plan", str(scenes_dir / "sphere_radius.usda"), "--samples", "48", "--horizon", "10"]
    assert main([*argv, "--no-gate", "--steps", "40", "--json", "--out", str(out)]) == 0
    return out


def _copy_record(src, dst):
    for suffix in (".npz", ".json"):
        shutil.copy(src.with_name(src.name + suffix), dst.with_name(dst.name + suffix))


# -- geometry ---------------------------------------------------------------------------------


def test_ellipsoid_pose_reproduces_the_shape_matrix(rng):
    from scipy.spatial.transform import Rotation

    from planner.viewer.geometry import ellipsoid_pose

    for _ in range(20):
        L = rng.normal(size=(3, 3))
        wxyz, scale = ellipsoid_pose(L)
        R = Rotation.from_quat([*wxyz[1:], wxyz[0]]).as_matrix()
        M = R @ np.diag(scale)  # the drawn ellipsoid is {M v : |v| <= 1}
        np.testing.assert_allclose(M @ M.T, L @ L.T, atol=1e-10)


def test_mean_surface_of_an_uncertain_ball_has_the_rms_radius():
    from planner.viewer.geometry import mean_surface_mesh
    from scenes.distributions import parse_distribution
    from scenes.obstacle import UncertainObstacle
    from scenes.polynomial import parse_polynomial

    a, b = 0.10, 0.12
    T = np.eye(4)
    T[:3, 3] = [0.4, -0.2, 0.5]
    ob = UncertainObstacle(
        "/World/Obstacles/Ball", parse_polynomial("x**2 + y**2 + z**2 - w**2", ("x", "y", "z", "w")), ("w",),
        (parse_distribution(f"uniform({a}, {b})"),), local_to_world=T,
    )  # fmt: skip
    vertices, faces = mean_surface_mesh(ob, 0.05, resolution=40)
    rms = np.sqrt((b**3 - a**3) / (3 * (b - a)))  # E[o] = |p|^2 - E[w^2]
    radius = np.linalg.norm(vertices - T[:3, 3], axis=1)
    assert len(faces) > 100
    assert np.max(np.abs(radius - rms)) < 0.01
    # outward winding: face normals point away from the centre
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.mean(np.einsum("ij,ij->i", normals, tri.mean(1) - T[:3, 3]) > 0) > 0.99


# -- run records ------------------------------------------------------------------------------


def _corrupt(case, path):
    npz, js = path.with_name(path.name + ".npz"), path.with_name(path.name + ".json")
    if case == "missing":
        npz.unlink()
    elif case == "json":
        js.write_text("{not json")
    elif case == "format":
        js.write_text(json.dumps({"format": "something-else/1"}))
    elif case == "npz":
        npz.write_bytes(b"PK\x03\x04 this is not a zip archive")
    else:
        with np.load(npz) as data:
            arrays = {k: data[k] for k in data.files}
        if case == "shape":
            arrays["u"] = arrays["u"][:-1]
        elif case == "nan":
            arrays["q_true"][1, 2] = np.nan
        elif case == "verdict":
            arrays["verdict"] = np.full(arrays["verdict"].shape, "maybe", dtype="U16")
        elif case == "risk":
            doc = json.loads(js.read_text())
            doc["risk"] = "low"
            js.write_text(json.dumps(doc))
        np.savez(npz, **arrays)


@pytest.mark.parametrize(
    "case, needle",
    [
        ("missing", "BAD.npz is missing beside BAD.json"),
        ("json", "not valid JSON"),
        ("format", "not a riskmppi run record"),
        ("npz", "corrupt"),
        ("shape", "u must have shape"),
        ("nan", "non-finite"),
        ("verdict", "unknown values"),
        ("risk", '"risk"'),
    ],
)
def test_view_refuses_bad_run_records(run_record, tmp_path, capsys, case, needle):
    bad = tmp_path / "BAD"
    _copy_record(run_record, bad)
    _corrupt(case, bad)
    assert main(["view", str(bad), "--port", str(_free_port())]) == 2
    err = capsys.readouterr().err
    assert needle in err and "BAD" in err and "Traceback" not in err


def test_view_names_what_it_looked_for(tmp_path, capsys):
    """A run record that is not there, and a file that is no run record: the paths it tried, and
    what a run record is."""
    assert main(["view", str(tmp_path / "nothing.json")]) == 2
    err = capsys.readouterr().err
    assert "no such run record (looked for nothing.json and nothing.npz" in err and "Traceback" not in err
    spec = tmp_path / "grid.toml"
    spec.write_text("name = 'x'\n")
    assert main(["view", str(spec)]) == 2
    err = capsys.readouterr().err
    assert "not a .toml file" in err and "OUT.json + OUT.npz" in err


def test_view_refuses_bad_arguments(run_record, capsys):
    assert main(["view", str(run_record), "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err
    assert main(["view", str(run_record), "--scene", "/nonexistent.usda"]) == 2
    assert "nonexistent" in capsys.readouterr().err
    for host in ("bad.invalid", "203.0.113.7"):  # unknown name; an address of no local interface
        assert main(["view", str(run_record), "--host", host, "--geometry", "collision"]) == 2
        err = capsys.readouterr().err
        assert "--host" in err and "Traceback" not in err


def test_view_refuses_a_scene_of_another_robot_with_as_many_joints(run_record, tmp_path, scenes_dir, capsys):
    """An xArm7 run replayed on a Panda scene (both 7 joints) was served without a word: the
    record's robot must be the scene's."""
    import json

    other = tmp_path / "other"
    _copy_record(run_record, other)
    doc = json.loads(other.with_name("other.json").read_text())
    assert doc["robot"] == "panda"
    doc["robot"] = "UF_ROBOT"
    other.with_name("other.json").write_text(json.dumps(doc))
    assert main(["view", str(other), "--scene", str(scenes_dir / "sphere_radius.usda"), "--exit-after", "0"]) == 2
    err = capsys.readouterr().err
    assert "it ran robot 'UF_ROBOT', the scene's is 'panda'" in err and "Traceback" not in err


def test_view_command_serves_and_prints_the_url(run_record, capsys):
    port = _free_port()
    argv = ["view", str(run_record), "--port", str(port), "--geometry", "collision", "--exit-after", "0"]
    assert main(argv) == 0
    assert f"http://127.0.0.1:{port}" in capsys.readouterr().out


def test_record_frames_follow_the_record(run_record):
    from planner.viewer.feeds import RecordFrames, load_run_checked
    from scenes.robots import load_robot

    arrays, doc = load_run_checked(run_record)
    frames = RecordFrames(arrays, doc, load_robot("panda"))
    steps = len(arrays["u"])
    assert len(frames) == steps + 1
    for t in (0, steps // 2, steps - 1, steps):
        info = frames(t)
        np.testing.assert_array_equal(info.q, arrays["q_true"][t])
        np.testing.assert_array_equal(info.trail, arrays["ee"][: t + 1])
        last = min(t, steps - 1)
        assert info.fallbacks == int(arrays["fallback"][: last + 1].sum())
        assert info.rejections == int(arrays["gate_attempts"][: last + 1].sum())
        np.testing.assert_array_equal(info.park, arrays["park"][last])  # the park drawn is the record's
        assert info.applied == (str(arrays["applied"][t]) if t < steps else "plan")
        if t < steps:
            np.testing.assert_array_equal(info.rollouts_ee, arrays["rollouts_ee"][t])
            centres, axes = info.ellipsoids
            assert centres.shape == (8, 3) and axes.shape == (8, 3, 3)
        else:
            assert info.rollouts_ee.size == 0 and info.ellipsoids is None


# -- the server, its controls and a real browser ----------------------------------------------


def _tree_prefixes(viewer) -> set[str]:
    return {"/" + name.split("/")[1] for name in viewer.server.scene._handle_from_node_name}


def test_replay_controls_and_headless_browser(run_record, tmp_path):
    from scipy.spatial.transform import Rotation

    from planner.viewer.feeds import load_run_checked, open_replay
    from planner.viewer.server import ViewerConfig

    arrays, _ = load_run_checked(run_record)
    config = ViewerConfig(port=_free_port(), geometry="collision", light_rendering=True)
    viewer = open_replay(run_record, config)
    try:
        names = viewer.scene_node_names()
        assert {"/robot", "/obstacles", "/rollouts", "/goal", "/ellipsoids"} <= _tree_prefixes(viewer)
        assert "/obstacles/Sphere/contour" in names and "/rollouts/sampled" in names
        assert "/robot/panda_link7" in names

        # time slider: the robot is posed at q_true[t] (quaternion and position of every link)
        t = 3
        viewer.controls.time_slider.value = t
        assert viewer._last_info.step == t and "**step** 3" in viewer.controls.status.content
        links = viewer.drawing.chain.forward_numpy(arrays["q_true"][t])
        for link, node in viewer.drawing.robot_nodes.items():
            T = links[viewer.drawing.chain.link_index(link)]
            np.testing.assert_allclose(node.position, T[:3, 3], atol=1e-6)
            w, x, y, z = node.wxyz
            np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), T[:3, :3], atol=1e-6)

        # rollouts slider: k rollouts of H points -> k (H - 1) segments
        H = arrays["rollouts_ee"].shape[2]
        viewer.controls.rollout_slider.value = 3
        assert viewer.drawing.rollout_node.points.shape == (3 * (H - 1), 2, 3)
        np.testing.assert_allclose(
            viewer.drawing.chosen_node.points[0, 0], arrays["rollouts_ee"][t, 0, 0], atol=1e-6
        )

        # ellipsoids: posed on the unit sphere and coloured by their own verdicts
        from planner.viewer.scene import VERDICT_COLOURS
        from planner.viewer.server import StepInfo

        info = viewer._last_info
        centres, axes = info.ellipsoids
        verdicts = ["certified", "unsafe", "undecided", "skipped"] * 2
        viewer.update(
            StepInfo(step=t, q=info.q, ellipsoids=(centres, axes), ellipsoid_verdicts=verdicts), force=True
        )
        viewer.flush()
        for k, node in enumerate(viewer.drawing.ellipsoid_nodes.values()):
            assert tuple(node.color) == VERDICT_COLOURS[verdicts[k]] and node.visible
            w, x, y, z = node.wxyz
            M = Rotation.from_quat([x, y, z, w]).as_matrix() @ np.diag(node.scale)
            np.testing.assert_allclose(M @ M.T, axes[k] @ axes[k].T, atol=1e-6)
            np.testing.assert_allclose(node.position, centres[k], atol=1e-6)
        assert not viewer.drawing.rollout_node.visible  # that StepInfo has no rollouts
        viewer.controls.ellipsoid_checkbox.value = False
        assert not any(node.visible for node in viewer.drawing.ellipsoid_nodes.values())
        viewer.controls.ellipsoid_checkbox.value = True
        viewer.controls.time_slider.value = t

        # step button: next frame
        viewer.step()
        assert viewer._last_info.step == t + 1

        # Delta slider re-meshes: a smaller Delta means a larger unsafe region
        extent = np.ptp(viewer.drawing.contour_nodes["Sphere"].vertices, axis=0).max()
        viewer.controls.delta_slider.value = 0.01
        assert viewer.drawing.contour_delta == pytest.approx(0.01)
        assert np.ptp(viewer.drawing.contour_nodes["Sphere"].vertices, axis=0).max() > extent + 0.01

        # play runs the frames to the end, then stops
        viewer.controls.speed_slider.value = 60
        viewer.toggle_pause()
        deadline = time.monotonic() + 10
        while not viewer.paused and time.monotonic() < deadline:
            time.sleep(0.05)
        assert viewer.paused and viewer._last_info.step == len(arrays["q_true"]) - 1

        viewer.controls.time_slider.value = 3
        _browser_screenshot(viewer.url, tmp_path / "view.png")
    finally:
        viewer.close()


def _browser_screenshot(url: str, path) -> None:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium): browser check skipped")
    width, height = 1024, 640
    cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
           "--enable-unsafe-swiftshader", f"--window-size={width},{height}", "--virtual-time-budget=6000",
           f"--screenshot={path}", url]  # fmt: skip
    subprocess.run(cmd, capture_output=True, timeout=180, check=True)
    from PIL import Image

    image = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert image.shape == (height, width, 3)
    assert image.std() > 10, "the screenshot is blank"
    # the 3-D viewport only: without the software-rendering notice (top left) and the panel (right)
    view = image.copy()
    view[:170, :330] = 255
    view[:, width - 340 :] = 255
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    reddish = np.sum((r > g + 50) & (r > b + 20))  # risk contour (over the mean surface)
    greenish = np.sum((g > r + 40) & (g > b + 40))  # goal sphere
    assert reddish > 200 and greenish > 50, (reddish, greenish)


def test_live_viewer_holds_the_closed_loop_while_paused(scenes_dir, device):
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, GateConfig, RunConfig
    from planner.mpc.mppi import MPPIConfig
    from planner.viewer.feeds import attach_live_viewer, finish_live_view
    from planner.viewer.server import ViewerConfig

    scene = scenes.load(str(scenes_dir / "sphere_radius.usda"))
    config = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=32, horizon=8),
        gate=GateConfig(enabled=False),
        run=RunConfig(max_steps=6, audit_draws=10),
    )
    seen = []
    loop = ClosedLoop(scene, config, device=device, progress=lambda step, info: seen.append(step))
    viewer = attach_live_viewer(loop, ViewerConfig(port=_free_port(), geometry="collision"))
    try:
        viewer.toggle_pause()
        result = {}
        worker = threading.Thread(target=lambda: result.update(r=loop.run()), daemon=True)
        worker.start()

        def wait_for(count):
            deadline = time.monotonic() + 60
            while len(seen) < count and time.monotonic() < deadline:
                time.sleep(0.02)
            time.sleep(0.3)  # would the loop run on?

        wait_for(1)
        assert seen == [0], "the loop must wait in its callback while paused"
        viewer.flush()
        assert viewer._last_info.step == 0 and "paused" in viewer.controls.status.content
        np.testing.assert_allclose(viewer._last_info.q, loop.simulation.q[0].double().cpu().numpy())
        # the drawn rollouts: the viewer's float64 FK of the handed-over joint paths must match the
        # planner's own (Warp) end-effector paths of its lowest-cost rollouts
        expected = loop._shown_rollouts()[: int(viewer.controls.rollout_slider.value)]
        drawn = viewer.drawing.rollout_node.points
        assert viewer.drawing.rollout_node.visible and drawn.shape == (
            expected.shape[0] * (expected.shape[1] - 1),
            2,
            3,
        )
        np.testing.assert_allclose(drawn[:, 0], expected[:, :-1].reshape(-1, 3), atol=1e-4)
        viewer.step()
        wait_for(2)
        assert seen == [0, 1]
        viewer.toggle_pause()
        worker.join(timeout=60)
        assert not worker.is_alive()
        steps = len(result["r"].arrays["u"])
        assert seen == list(range(steps))
        assert {"/robot", "/obstacles", "/rollouts"} <= _tree_prefixes(viewer)
        # after the run, the same port serves a replay of it, at its last frame
        port = viewer.server.get_port()
        replay = finish_live_view(viewer, loop, result["r"], block=False)
        viewer = replay
        assert replay.server.get_port() == port and replay.controls.time_slider.max == steps
        np.testing.assert_array_equal(replay._last_info.q, result["r"].arrays["q_true"][-1])
    finally:
        viewer.close()


def test_planning_without_view_does_not_import_viser():
    code = (
        "import sys, planner.cli, planner.loop.closed_loop, planner.commands.plan, planner.viewer.server, planner.viewer.feeds; "
        "planner.cli.build_parser(); assert 'viser' not in sys.modules, 'viser imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_record_frames_colour_a_fallback_by_its_own_check(run_record):
    from planner.viewer.feeds import RecordFrames, load_run_checked
    from scenes.robots import load_robot

    arrays, doc = load_run_checked(run_record)
    arrays = dict(arrays)
    for name, value in (("verdict", "unsafe"), ("fallback", True), ("uncertified_fallback", False)):
        arrays[name] = arrays[name].copy()
        arrays[name][2] = value
    frames = RecordFrames(arrays, doc, load_robot("panda"))
    info = frames(2)
    assert info.verdict == "unsafe" and info.fallback and set(info.ellipsoid_verdicts) == {"certified"}
    arrays["uncertified_fallback"][2] = True
    assert set(RecordFrames(arrays, doc, load_robot("panda"))(2).ellipsoid_verdicts) == {"undecided"}


def test_live_ellipsoids_take_the_certifiers_verdicts(scenes_dir):
    import scenes
    from planner.loop.closed_loop import ClosedLoop
    from planner.loop.config import ClosedLoopConfig, GateConfig, RunConfig
    from planner.mpc.mppi import MPPIConfig
    from planner.safety.certify import VERDICT_NAMES
    from planner.viewer.feeds import attach_live_viewer
    from planner.viewer.scene import VERDICT_COLOURS
    from planner.viewer.server import ViewerConfig

    scene = scenes.load(str(scenes_dir / "sphere_radius.usda"))
    config = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=32, horizon=8),
        gate=GateConfig(certify_sos=False),
        run=RunConfig(max_steps=3, audit_draws=10),
    )
    loop = ClosedLoop(scene, config)
    viewer = attach_live_viewer(loop, ViewerConfig(port=_free_port(), geometry="collision", max_rate_hz=1e9))
    try:
        loop.run()
        viewer.flush()
        last = loop.gate.certify.last  # planner/safety/adapter.py keeps the last Certification
        order = {"unsafe": 0, "undecided": 1, "certified": 2}
        worst = [min((VERDICT_NAMES[int(v)] for v in row), key=order.get) for row in last.verdict]
        assert viewer._last_info.ellipsoid_verdicts == worst
        centres, _ = loop.gate.last_ellipsoids
        # the committed park is drawn at its end effector
        park = loop.robot.kinematic_chain().forward_numpy(loop.selector.hold.park)
        ee = park[loop.robot.kinematic_chain().link_index(loop.robot.end_effector_link), :3, 3]
        assert viewer.drawing.park_node.visible
        np.testing.assert_allclose(viewer.drawing.park_node.position, ee, atol=1e-6)
        for k, node in enumerate(viewer.drawing.ellipsoid_nodes.values()):
            assert tuple(node.color) == VERDICT_COLOURS[worst[k]]
            np.testing.assert_allclose(node.position, centres[k], atol=1e-6)
    finally:
        viewer.close()


def test_plan_with_view_serves_live_then_replay_until_interrupted(scenes_dir):
    import signal

    port = _free_port()
    cmd = [sys.executable, "-m", "planner.cli", "plan", str(scenes_dir / "sphere_radius.usda"), "--samples", "32",
           "--horizon", "8", "--steps", "4", "--no-gate", "--view", "--port", str(port)]  # fmt: skip
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    # a shell without job control starts background commands with SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler (so Ctrl+C would do nothing): give the child the default
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    lines = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            if "replay at" in line:
                break
        assert any(f"viewer: http://127.0.0.1:{port}" in line for line in lines), lines
        assert any(f"replay at http://127.0.0.1:{port}" in line for line in lines), lines
        import urllib.request

        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as page:  # still serving
            assert page.status == 200 and b"<html" in page.read(4096).lower()
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:  # say where it hangs
            proc.send_signal(signal.SIGABRT)  # PYTHONFAULTHANDLER: every thread's stack on stderr
            out, err = proc.communicate(timeout=30)
            stacks = err.split("Extension modules")[0]  # faulthandler's list of modules comes last
            raise AssertionError(
                f"plan --view did not exit after Ctrl+C; its threads:\n{stacks[-6000:]}"
            ) from None
        assert proc.returncode == 0, err
        assert "reached the goal" in out or "did NOT reach the goal" in out
    finally:
        if proc.poll() is None:
            proc.kill()
