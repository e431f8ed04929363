"""MPPI's Newton contact-force collision term (planner.costs.contact.NewtonContactCost) and the closed
loop's ``collision`` option: the adapter equals ContactForceCost, is 0 far from the risk contour
and positive inside it, the option validates and resolves, and a contact-cost run reaches the goal."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from planner.costs.collision import CollisionSum
from planner.costs.contact import ContactForceCost, NewtonContactCost, obstacle_contact_meshes
from planner.costs.risk import RiskContourCost
from planner.errors import InputError
from planner.loop.closed_loop import ClosedLoop
from planner.loop.config import ClosedLoopConfig, CollisionConfig, GateConfig, RunConfig
from planner.loop.select import SelectConfig
from planner.mpc.mppi import MPPIConfig
from scenes.meshing import risk_contour_mesh
from scenes.robots import load_robot

DELTA_O = 0.05
RESOLUTION = 16  # coarse marching cubes (~2k triangles): Newton on the CPU stays fast


@pytest.fixture(scope="module")
def sphere_scene(scenes_dir):
    import scenes

    return scenes.load(scenes_dir / "sphere_radius.usda")


def _posed_hull_vertices(robot, q: np.ndarray) -> np.ndarray:
    """World points (M, 3) of every link's collision hull at q (nq,), float64 reference FK."""
    chain = robot.kinematic_chain()
    T = chain.forward_numpy(q)
    points = [
        shape.hull_vertices() @ T[l, :3, :3].T + T[l, :3, 3]
        for l, link in enumerate(chain.link_names)
        for shape in robot.collision_shapes(link)
    ]
    return np.concatenate(points)


def _far_and_inside(robot, scene, rng, count: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """A configuration whose collision hulls are all > 0.4 m from the sphere's centre, and one with
    a hull vertex within 0.06 m of it (inside the mean sphere, radius >= 0.10 m, so inside every
    risk contour): found by random search over the joint limits."""
    centre = scene.obstacles[0].local_to_world[:3, 3]
    qs = rng.uniform(robot.lower, robot.upper, size=(count, robot.nq))
    far = inside = None
    for q in qs:
        d = np.linalg.norm(_posed_hull_vertices(robot, q) - centre, axis=1).min()
        if far is None and d > 0.4:
            far = q
        if inside is None and d < 0.06:
            inside = q
        if far is not None and inside is not None:
            return far, inside
    raise AssertionError("random search found no far / inside configuration")


def test_newton_contact_cost_equals_contact_force_cost_and_sees_the_risk_contour(sphere_scene, device, rng):
    robot = load_robot("panda")
    far, inside = _far_and_inside(robot, sphere_scene, rng)
    n, h = 2, 3
    q = np.asarray(sphere_scene.start) + rng.normal(0.0, 0.3, size=(n, h, robot.nq))
    q[0, 0], q[1, 2] = far, inside
    states = np.concatenate([q, rng.normal(0.0, 1.0, size=q.shape)], axis=-1)  # qd must be ignored
    states_t = torch.tensor(states, dtype=torch.float32, device=device)

    cost = NewtonContactCost.from_scene(robot, sphere_scene.obstacles, DELTA_O, sample_count=n, horizon=h,
                                        device=device, mesh_resolution=RESOLUTION)  # fmt: skip
    force = cost(states_t)
    assert force.shape == (n, h) and force.data_ptr() == cost.contact.force.ptr  # zero-copy result
    value = force.cpu().double().numpy()

    # independent construction, fed the q part directly
    meshes = [risk_contour_mesh(o, DELTA_O, RESOLUTION) for o in sphere_scene.obstacles]
    reference = ContactForceCost(robot, meshes, n, h, device)
    reference.evaluate(wp.array(q.astype(np.float32), dtype=wp.float32, device=device))
    np.testing.assert_allclose(value, reference.force.numpy(), rtol=1e-5, atol=1e-3)
    assert value[0, 0] == 0.0  # far from the obstacle: exactly no force
    assert value[1, 2] > 1.0  # a link inside the risk contour: a real force [N]

    # float64 states give the same force; the persistent q buffer is reused, not reallocated
    buffer = cost.q.data_ptr()
    np.testing.assert_allclose(cost(states_t.double()).cpu().numpy(), value, rtol=1e-6, atol=1e-6)
    assert cost.q.data_ptr() == buffer
    with pytest.raises(ValueError, match="states"):
        cost(states_t[:1])


def test_obstacle_contact_meshes_prefers_the_scanned_mesh(sphere_scene):
    box = trimesh.creation.box(extents=[0.1, 0.2, 0.3])
    scanned = dataclasses.replace(
        sphere_scene.obstacles[0], mesh=(np.asarray(box.vertices), np.asarray(box.faces))
    )
    (mesh,) = obstacle_contact_meshes([scanned], DELTA_O, RESOLUTION)
    np.testing.assert_array_equal(mesh[0], box.vertices)
    (contour,) = obstacle_contact_meshes(sphere_scene.obstacles, DELTA_O, RESOLUTION)
    reference = risk_contour_mesh(sphere_scene.obstacles[0], DELTA_O, RESOLUTION)
    np.testing.assert_array_equal(contour[1], reference[1])


def test_collision_option_validates_and_resolves(sphere_scene):
    assert CollisionConfig(term="auto").resolved("cpu") == "risk"
    assert CollisionConfig(term="auto").resolved("cuda:0") == "both"
    for mode in ("risk", "contact", "both"):
        assert (
            CollisionConfig(term=mode).resolved("cpu")
            == mode
            == CollisionConfig(term=mode).resolved("cuda:0")
        )
    with pytest.raises(
        InputError, match="collision.term = 'mesh': expected one of auto, risk, contact, both"
    ):
        CollisionConfig(term="mesh")
    with pytest.raises(InputError, match="contact_mesh_resolution"):
        CollisionConfig(contact_mesh_resolution=2)
    with pytest.raises(InputError, match="collision.contact_shapes = 'spheres'"):
        CollisionConfig(contact_shapes="spheres")
    with pytest.raises(InputError, match="contact_margin"):
        CollisionConfig(contact_margin=float("nan"))

    def small(**collision) -> ClosedLoopConfig:
        return ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=4, horizon=3),
            gate=GateConfig(enabled=False),
            collision=CollisionConfig(contact_mesh_resolution=RESOLUTION, **collision),
        )

    auto = ClosedLoop(sphere_scene, small())  # CPU: auto is the risk term
    assert auto.collision == "risk" and isinstance(auto.contact, RiskContourCost)
    both = ClosedLoop(sphere_scene, small(term="both"))
    assert both.collision == "both" and isinstance(both.contact, CollisionSum)
    risk_term, contact_term = both.contact.terms
    states = torch.zeros(4, 3, 14)
    states[..., :7] = torch.tensor(sphere_scene.start, dtype=torch.float32)
    torch.testing.assert_close(both.contact(states), risk_term(states) + contact_term(states))
    off = ClosedLoop(sphere_scene, small(term="contact", enabled=False))
    assert off.collision == "none" and off.contact is None


def test_auto_collision_on_each_device_runs_and_is_reported(sphere_scene, device):
    """``auto`` is the contact term on CUDA and the risk term on the CPU; a few steps run on either."""
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=16, horizon=4), gate=GateConfig(enabled=False),
                           collision=CollisionConfig(contact_mesh_resolution=RESOLUTION),
                           run=RunConfig(max_steps=3, audit_draws=10))  # fmt: skip
    loop = ClosedLoop(sphere_scene, cfg, device=device)
    expected = "both" if device.startswith("cuda") else "risk"
    assert loop.collision == expected
    out = loop.run().outcome
    assert out["collision"] == expected and out["steps"] == 3
    assert "contact" in loop.cost.terms and torch.isfinite(loop.cost.terms["contact"]).all()


def test_plan_command_reports_the_collision_term(scenes_dir, capsys):
    import json

    from planner.cli import main

    scene = str(scenes_dir / "sphere_radius.usda")
    for option, expected in (("auto", "risk"), ("contact", "contact")):
        argv = ["plan", scene, "--samples", "16", "--horizon", "4", "--steps", "2", "--no-gate", "--json",
                "--collision", option]  # fmt: skip
        assert main(argv) == 0
        assert json.loads(capsys.readouterr().out)["collision"] == expected


def test_plan_command_rejects_a_bad_collision_option(scenes_dir, capsys):
    from planner.cli import main

    assert main(["plan", str(scenes_dir / "sphere_radius.usda"), "--collision", "mesh"]) == 2
    err = capsys.readouterr().err
    assert "--collision" in err and "Traceback" not in err


def test_gated_run_with_the_contact_cost_reaches_the_goal(sphere_scene):
    """collision="contact" on the CPU (N = 64, H = 8, the default 24-cell contour mesh): ~15 s here.
    Recovery "retreat": with "detour" (then the default) this contact-only run holds 30 times and stalls
    (measured 2026-12-16; "retreat" reaches the goal in 33 steps), a case the recovery modes'
    comparison on one wedge task did not cover."""
    pytest.importorskip("planner.safety.certify")
    cfg = ClosedLoopConfig(mppi=MPPIConfig(sample_count=64, horizon=8), collision=CollisionConfig(term="contact"),
                           select=SelectConfig(recovery="retreat"),
                           run=RunConfig(max_steps=80, audit_draws=50))  # fmt: skip
    loop = ClosedLoop(sphere_scene, cfg)
    assert isinstance(loop.contact, NewtonContactCost)
    out = loop.run().outcome
    assert out["collision"] == "contact"
    assert out["success"], out
    assert out["uncertified_commands"] == 0 and out["audit"]["collision_frequency"] == 0.0
    assert out["certified_steps"] == out["steps"]  # plan steps and holds, every one certified


@pytest.mark.cuda
def test_contact_cost_in_a_captured_cuda_graph(device, sphere_scene):
    """The adapter (copy into its q buffer + Newton collide + force) replays in a torch CUDA graph."""
    if not device.startswith("cuda"):
        pytest.skip("CUDA graph capture needs a CUDA device")
    robot = load_robot("panda")
    rng = np.random.default_rng(3)
    far, inside = _far_and_inside(robot, sphere_scene, rng)
    n, h = 2, 2
    cost = NewtonContactCost.from_scene(robot, sphere_scene.obstacles, DELTA_O, sample_count=n, horizon=h,
                                        device=device, mesh_resolution=RESOLUTION)  # fmt: skip
    states = torch.zeros(n, h, 14, device=device)
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        cost(states)  # warm-up outside the capture (kernels loaded)
    torch.cuda.current_stream().wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        force = cost(states)
    q = np.stack([np.stack([far, inside]), np.stack([inside, far])])
    states[..., :7] = torch.tensor(q, dtype=torch.float32, device=device)
    graph.replay()
    torch.cuda.synchronize()
    # The reference is the same force evaluated directly, outside any graph, on the same card (a
    # machine with only Warp's CUDA half, no CPU compiler, still runs this test).
    reference = ContactForceCost(
        robot, [risk_contour_mesh(sphere_scene.obstacles[0], DELTA_O, RESOLUTION)], n, h, device
    )
    reference.evaluate(wp.array(q.astype(np.float32), dtype=wp.float32, device=device))
    wp.synchronize_device(device)
    np.testing.assert_allclose(force.cpu().numpy(), reference.force.numpy(), rtol=1e-3, atol=1e-1)
    assert force[0, 1].item() > 1.0 and force[0, 0].item() == 0.0


def test_contact_term_collides_the_gates_inflated_ellipsoids(sphere_scene):
    """contact_shapes="ellipsoids": the Newton model holds one ellipsoid per link, those of
    ``step_inflated_table`` for the loop's noise, Delta_ell and margin; "links" (default) keeps the hulls."""
    from planner.safety.link_ellipsoids import step_inflated_table

    def small(**collision) -> ClosedLoopConfig:
        return ClosedLoopConfig(
            mppi=MPPIConfig(sample_count=4, horizon=2),
            gate=GateConfig(enabled=False),
            collision=CollisionConfig(term="contact", contact_mesh_resolution=RESOLUTION, **collision),
        )

    loop = ClosedLoop(sphere_scene, small(contact_shapes="ellipsoids", contact_margin=0.02))
    model = loop.contact.contact
    robot = loop.robot
    assert model.link_ellipsoids is not None
    expected = step_inflated_table(
        robot, np.full(robot.nq, loop.config.mppi.dt * loop.motion.std), loop.budget.delta_ell,
        "gaussian" if loop.motion.gaussian else "any", 0.02,
    )  # fmt: skip
    assert set(model.link_ellipsoids) == set(expected) == set(robot.ellipsoid_links)
    for link, (centre, axes) in expected.items():
        np.testing.assert_allclose(model.link_ellipsoids[link][0], centre)
        np.testing.assert_allclose(model.link_ellipsoids[link][1], axes)
    hulls = ClosedLoop(sphere_scene, small())
    assert hulls.contact.contact.link_ellipsoids is None


@pytest.mark.slow
def test_franka_hearts_with_the_contact_term_needs_no_fallback():
    """The contact term alone with the gate's inflated ellipsoids on the main scene (N = 100, CPU,
    ~40 s): the goal in <= 30 steps and the gate rejects (almost) nothing, because the contact term
    sees what the gate certifies."""
    import scenes

    scene = scenes.load("scenes/franka_hearts.usda")
    cfg = ClosedLoopConfig(
        mppi=MPPIConfig(sample_count=100),
        collision=CollisionConfig(term="contact", contact_shapes="ellipsoids"),
        run=RunConfig(max_steps=60, audit_draws=100),
    )
    out = ClosedLoop(scene, cfg).run().outcome
    assert out["success"] and out["steps"] <= 30, out
    assert out["fallbacks"] == 0 and out["certification_failures"] <= 3, out
    assert out["audit"]["collision_frequency"] == 0.0
