"""Newton contact-force cost: zero when far, positive on contact, growing with penetration,
batched equal to per-state, robot-vs-obstacle pairs only, zero-copy input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
import warp as wp

from planner.costs.contact import ContactForceCost
from planner.warp_bridge import to_torch, to_warp
from scenes.robots import load_robot

START = {
    "panda": np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]),
    "ur5e": np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0]),
}


def _ik(robot, q, target, iterations=60):
    """Damped least-squares IK on the float64 reference FK (position and orientation)."""
    chain = robot.kinematic_chain()
    ee = chain.link_index(robot.end_effector_link)

    def error(q):
        T = chain.forward_numpy(q)[ee]
        rot = 0.5 * sum(np.cross(T[:3, i], target[:3, i]) for i in range(3))
        return np.concatenate([target[:3, 3] - T[:3, 3], rot])

    for _ in range(iterations):
        e = error(q)
        J = np.stack([(e - error(q + 1e-7 * np.eye(len(q))[i])) / 1e-7 for i in range(len(q))], axis=1)
        q = q + np.linalg.solve(J.T @ J + 1e-9 * np.eye(len(q)), J.T @ e)
    assert np.abs(error(q)).max() < 1e-7
    return q


def _lowest_point(robot, q, centre_xy, half_xy=0.07):
    """Lowest world z of the robot's collision geometry above the square |xy - centre| <= half
    (the footprint of the test box), float64 reference."""
    chain = robot.kinematic_chain()
    T = chain.forward_numpy(q)
    lowest = np.inf
    for l, link in enumerate(chain.link_names):
        for shape in robot.collision_shapes(link):
            v = shape.hull_vertices() @ T[l, :3, :3].T + T[l, :3, 3]
            above = np.all(np.abs(v[:, :2] - centre_xy) <= half_xy, axis=1)
            if above.any():
                lowest = min(lowest, float(v[above, 2].min()))
    return lowest


def _descent(robot, depths):
    """States that lower the end effector straight down by ``depths`` [m] from the start pose."""
    chain = robot.kinematic_chain()
    start = chain.forward_numpy(START[robot.name])[chain.link_index(robot.end_effector_link)]
    states, q = [], START[robot.name]
    for d in depths:
        target = start.copy()
        target[2, 3] -= d
        q = _ik(robot, q, target)
        states.append(q)
    return start, np.array(states)


def _box(centre, extents):
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return np.asarray(box.vertices), np.asarray(box.faces)


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_zero_far_positive_touching_growing_with_depth(name):
    """A box top just under the end effector; the arm descends in 4 mm steps."""
    robot = load_robot(name)
    start, states = _descent(robot, np.linspace(0.0, 0.048, 13))
    lowest = np.array([_lowest_point(robot, q, start[:2, 3]) for q in states])
    top = lowest[0] - 0.01  # 1 cm clearance at the first state
    box = _box([start[0, 3], start[1, 3], top - 0.1], [0.14, 0.14, 0.2])
    cost = ContactForceCost(robot, [box], 1, len(states), "cpu", alpha_c=0.5)
    values = cost.evaluate(wp.array(states[None].astype(np.float32), dtype=wp.float32)).numpy()[0]
    force = cost.force.numpy()[0]
    np.testing.assert_allclose(values, 0.5 * force, rtol=1e-5)
    depth = top - lowest
    assert np.all(values[depth < -1e-3] == 0.0)
    assert np.all(values[depth > 1e-3] > 0.0)
    touching = depth > 1e-3
    assert touching.sum() >= 8
    assert np.all(np.diff(values[touching]) > 0), values  # strictly growing with penetration
    assert not cost.overflowed()


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_zero_when_far_for_random_states(name, rng):
    robot = load_robot(name)
    far = _box([3.0, 3.0, 0.5], [0.3, 0.3, 0.3])
    cost = ContactForceCost(robot, [far], 4, 3, "cpu")
    q = rng.uniform(np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), size=(4, 3, robot.nq))
    values = cost.evaluate(wp.array(q.astype(np.float32), dtype=wp.float32)).numpy()
    np.testing.assert_array_equal(values, 0.0)
    assert cost.contact_count() == 0


def test_only_robot_obstacle_pairs():
    robot = load_robot("panda")
    meshes = [_box([0.5, 0.0, 0.2], [0.1, 0.1, 0.1]), _box([0.0, 0.5, 0.2], [0.1, 0.1, 0.1])]
    cost = ContactForceCost(robot, meshes, 2, 2, "cpu")
    pairs = cost.pairs.numpy()
    world = cost.model.shape_world.numpy()
    assert np.all((world[pairs[:, 0]] == -1) ^ (world[pairs[:, 1]] == -1))
    robot_colliders = len(pairs) // (2 * 2 * 2)
    assert robot_colliders >= 9 and len(pairs) == robot_colliders * 4 * 2
    assert cost.obstacle_convex == [True, True]


def test_batched_equals_per_state(rng):
    robot = load_robot("ur5e")
    start, states = _descent(robot, np.linspace(0.0, 0.03, 6))
    top = _lowest_point(robot, states[0], start[:2, 3]) - 0.005
    box = _box([start[0, 3], start[1, 3], top - 0.1], [0.14, 0.14, 0.2])
    q = (states + rng.normal(0.0, 0.01, size=states.shape)).reshape(2, 3, robot.nq)
    batched = ContactForceCost(robot, [box], 2, 3, "cpu").evaluate(
        wp.array(q.astype(np.float32), dtype=wp.float32)
    )
    batched = batched.numpy()
    single = ContactForceCost(robot, [box], 1, 1, "cpu")
    for n in range(2):
        for h in range(3):
            one = single.evaluate(wp.array(q[n, h][None, None].astype(np.float32), dtype=wp.float32)).numpy()
            np.testing.assert_allclose(batched[n, h], one[0, 0], rtol=1e-4, atol=1e-3)
    assert np.count_nonzero(batched) >= 3


def test_non_convex_obstacle_interior_points_see_deep_penetration():
    """A non-convex (ring) obstacle stays a triangle surface to Newton, whose contacts vanish once
    the tool is more than half-way through a face; the interior points keep such states positive."""
    robot = load_robot("ur5e")
    start, states = _descent(robot, np.linspace(0.0, 0.08, 9))
    top = _lowest_point(robot, states[0], start[:2, 3]) - 0.005
    ring = trimesh.creation.annulus(r_min=0.12, r_max=0.36, height=0.3)  # its wall holds the tool
    ring.apply_translation([start[0, 3] - 0.24, start[1, 3], top - 0.15])  # away from the base
    mesh = (ring.vertices, ring.faces)
    q = wp.array(states[None].astype(np.float32), dtype=wp.float32)
    cost = ContactForceCost(robot, [mesh], 1, len(states), "cpu")
    assert cost.obstacle_convex == [False]
    values = cost.evaluate(q).numpy()[0]
    surface = (
        ContactForceCost(robot, [mesh], 1, len(states), "cpu", interior_points_per_link=0)
        .evaluate(q)
        .numpy()[0]
    )
    depth = top - np.array([_lowest_point(robot, s, start[:2, 3]) for s in states])
    assert values[0] == 0.0 and depth[0] < 0
    assert np.all(values[depth > 1e-3] > 0.0)
    assert np.all(values >= surface - 1e-3)
    lost = (depth > 0.03) & (surface == 0.0)  # what the surface contacts alone miss
    assert lost.any() and np.all(values[lost] > 0.0)


def test_torch_input_zero_copy():
    robot = load_robot("ur5e")
    start, states = _descent(robot, [0.0, 0.02])
    top = _lowest_point(robot, states[0], start[:2, 3]) - 0.005
    cost = ContactForceCost(
        robot, [_box([start[0, 3], start[1, 3], top - 0.1], [0.14, 0.14, 0.2])], 1, 2, "cpu"
    )
    q = torch.tensor(states[None], dtype=torch.float32)
    out = to_torch(cost.evaluate(to_warp(q, wp.float32)))
    assert out.data_ptr() == cost.cost.ptr
    assert out[0, 0] == 0 and out[0, 1] > 0
    q[0, 1] = q[0, 0]  # write through torch: the next evaluation sees it
    cost.evaluate(to_warp(q, wp.float32))
    assert out[0, 1] == 0


def test_bad_meshes():
    robot = load_robot("ur5e")
    with pytest.raises(ValueError, match=r"obstacle_meshes\[0\]: vertices must be finite"):
        ContactForceCost(robot, [(np.zeros((5, 2)), np.zeros((1, 3), int))], 1, 1, "cpu")
    with pytest.raises(ValueError, match=r"obstacle_meshes\[0\]: face indices must lie in \[0, 4\)"):
        ContactForceCost(robot, [(np.zeros((4, 3)), np.array([[0, 1, 7]]))], 1, 1, "cpu")
    with pytest.raises(ValueError, match="expected \\(vertices"):
        ContactForceCost(robot, [np.zeros(3)], 1, 1, "cpu")
    with pytest.raises(ValueError, match="sample_count and horizon"):
        ContactForceCost(robot, [], 0, 1, "cpu")
    empty = ContactForceCost(robot, [(np.zeros((0, 3)), np.zeros((0, 3), np.int64))], 1, 2, "cpu")
    assert empty.pair_count == 0
    np.testing.assert_array_equal(empty.evaluate(wp.zeros((1, 2, 6), dtype=wp.float32)).numpy(), 0.0)


@pytest.mark.skipif(not wp.is_cuda_available(), reason="needs CUDA")
def test_contact_cost_graph_capture_replays():
    device = "cuda:0"
    robot = load_robot("ur5e")
    start, states = _descent(robot, np.linspace(0.0, 0.03, 4))
    top = _lowest_point(robot, states[0], start[:2, 3]) - 0.005
    box = _box([start[0, 3], start[1, 3], top - 0.1], [0.14, 0.14, 0.2])
    cost = ContactForceCost(robot, [box], 1, 4, device)
    q = wp.zeros((1, 4, robot.nq), dtype=wp.float32, device=device)
    cost.evaluate(q)
    with wp.ScopedCapture(device) as capture:
        cost.evaluate(q)
    q.assign(states[None].astype(np.float32))
    wp.capture_launch(capture.graph)
    # reference: a second model evaluated directly (no graph) on the same states
    reference = (
        ContactForceCost(robot, [box], 1, 4, device)
        .evaluate(wp.array(states[None].astype(np.float32), dtype=wp.float32, device=device))
        .numpy()
    )
    assert reference[0, 0] == 0.0 and np.all(reference[0, 1:] > 0.0)
    np.testing.assert_allclose(cost.cost.numpy(), reference, rtol=1e-3, atol=1e-2)


def test_link_shape_options():
    robot = load_robot("ur5e")
    box = _box([0.5, 0.0, 0.0], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="link_shape 'capsule'"):
        ContactForceCost(robot, [box], 1, 1, "cpu", link_shape="capsule")
    with pytest.raises(ValueError, match="obstacle_sdf needs a CUDA device"):
        ContactForceCost(robot, [box], 1, 1, "cpu", obstacle_sdf=True)


def test_bounding_spheres_touch_whenever_the_hulls_do():
    """A link's bounding sphere contains its hull: descending onto a box, every state whose hulls
    touch has touching spheres, and the spheres touch first."""
    robot = load_robot("panda")  # mesh links (the UR5e file has primitives)
    start, states = _descent(robot, np.linspace(0.0, 0.04, 9))
    top = _lowest_point(robot, states[0], start[:2, 3]) - 0.01
    box = _box([start[0, 3], start[1, 3], top - 0.1], [0.14, 0.14, 0.2])
    q = wp.array(states[None].astype(np.float32), dtype=wp.float32)
    hull = ContactForceCost(robot, [box], 1, len(states), "cpu", interior_points_per_link=0)
    sphere = ContactForceCost(
        robot, [box], 1, len(states), "cpu", interior_points_per_link=0, link_shape="sphere"
    )
    hull_force = hull.evaluate(q).numpy()[0]
    sphere_force = sphere.evaluate(q).numpy()[0]
    assert hull_force[0] == 0.0 and hull_force[-1] > 0.0
    assert np.all(sphere_force[hull_force > 0] > 0)
    assert np.argmax(sphere_force > 0) < np.argmax(hull_force > 0)


@wp.kernel
def _signed_distance_kernel(mesh: wp.uint64, points: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
    i = wp.tid()
    query = wp.mesh_query_point_sign_normal(mesh, points[i], 10.0)
    closest = wp.mesh_eval_position(mesh, query.face, query.u, query.v)
    out[i] = query.sign * wp.length(points[i] - closest)  # > 0 outside


def _signed_distance(vertices, faces, points):
    mesh = wp.Mesh(
        points=wp.array(vertices, dtype=wp.vec3),
        indices=wp.array(faces.reshape(-1).astype(np.int32), dtype=wp.int32),
    )
    out = wp.zeros(len(points), dtype=float)
    wp.launch(_signed_distance_kernel, len(points), [mesh.id, wp.array(points, dtype=wp.vec3), out])
    return out.numpy()


def test_contact_resolution_contour_stays_close_to_the_fine_contour():
    """The planner's coarse contact mesh of a franka_hearts heart against a 96-cell one: every
    vertex of either lies within one coarse grid cell of the other surface, and the fine surface
    sticks out of the coarse one by at most a quarter cell."""
    import scenes
    from scenes.meshing import CONTACT_MESH_RESOLUTION, risk_contour_mesh

    scene = scenes.load("scenes/franka_hearts.usda")
    heart = scene.obstacles[0]
    fine = risk_contour_mesh(heart, scene.delta, 96)
    coarse = risk_contour_mesh(heart, scene.delta, CONTACT_MESH_RESOLUTION)
    cell = float(np.ptp(fine[0], axis=0).max()) / CONTACT_MESH_RESOLUTION
    to_fine = _signed_distance(*fine, coarse[0])
    to_coarse = _signed_distance(*coarse, fine[0])
    assert len(coarse[1]) < len(fine[1]) / 8
    assert np.abs(to_fine).max() < cell and np.abs(to_coarse).max() < cell
    assert to_coarse.max() < 0.25 * cell


@pytest.mark.parametrize("name", ["panda", "ur5e"])
def test_ellipsoid_link_shapes_touch_where_the_ellipsoid_reaches(name):
    """link_shape="ellipsoid" collides a polytope containing each given link-frame ellipsoid (an
    icosphere scaled by 1 / its inradius, mapped by c + A u) instead of the links: with only the end
    effector's ellipsoid (inflated by 2 cm) above a wide box, the cost is positive at every state
    whose ellipsoid dips below the box top (min z = c_z - |A^T e_z|, float64 reference), zero where
    even the scaled ellipsoid A / inradius stays above it, and grows with the depth."""
    from planner.safety.link_ellipsoids import ellipsoid_table, inflate_axes

    robot = load_robot(name)
    link = robot.ellipsoid_links[-1]
    centre, axes = ellipsoid_table(robot)[link]
    axes = inflate_axes(axes, np.array(0.02))
    chain = robot.kinematic_chain()
    start, states = _descent(robot, np.linspace(0.0, 0.08, 17))

    def lowest(q, scale=1.0):
        T = chain.forward_numpy(q)[chain.link_index(link)]
        world_axes = scale * T[:3, :3] @ axes
        return (T[:3, :3] @ centre + T[:3, 3])[2] - np.linalg.norm(world_axes[2])

    sphere = trimesh.creation.icosphere(subdivisions=1)
    inradius = np.min(np.einsum("fi,fi->f", sphere.face_normals, sphere.vertices[sphere.faces[:, 0]]))
    low = np.array([lowest(q) for q in states])
    low_outer = np.array([lowest(q, 1.0 / inradius) for q in states])
    top = min(low[0], low_outer[0]) - 0.005
    box = _box([start[0, 3], start[1, 3], top - 0.1], [0.5, 0.5, 0.2])
    q = wp.array(states[None].astype(np.float32), dtype=wp.float32)
    cost = ContactForceCost(
        robot, [box], 1, len(states), "cpu", link_shape="ellipsoid", link_ellipsoids={link: (centre, axes)}
    )
    force = cost.evaluate(q).numpy()[0]
    depth = top - low
    assert np.all(force[top - low_outer < -1e-3] == 0.0) and (top - low_outer < -1e-3).any()
    assert np.all(force[depth > 1e-3] > 0.0) and (depth > 1e-3).sum() >= 6
    assert np.all(np.diff(force[depth > 1e-3]) > 0)
    hull = ContactForceCost(robot, [box], 1, len(states), "cpu").evaluate(q).numpy()[0]
    assert np.count_nonzero(force) > np.count_nonzero(hull)  # the inflated ellipsoid reaches first


def test_ellipsoid_link_shape_arguments():
    robot = load_robot("ur5e")
    box = _box([0.5, 0.0, 0.0], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="link_ellipsoids must be given exactly"):
        ContactForceCost(robot, [box], 1, 1, "cpu", link_shape="ellipsoid")
    with pytest.raises(ValueError, match="'nope' is not a link"):
        ContactForceCost(
            robot,
            [box],
            1,
            1,
            "cpu",
            link_shape="ellipsoid",
            link_ellipsoids={"nope": (np.zeros(3), np.eye(3))},
        )
    link = robot.ellipsoid_links[0]
    with pytest.raises(ValueError, match="non-singular"):
        ContactForceCost(
            robot,
            [box],
            1,
            1,
            "cpu",
            link_shape="ellipsoid",
            link_ellipsoids={link: (np.zeros(3), np.zeros((3, 3)))},
        )


def test_contact_force_launchers_match_numpy(rng):
    """kernels.contact_cost's launchers on fresh random inputs against a float64 NumPy reference:
    joint coordinates from a rollout, and contact penalty forces summed per world (obstacles in
    world -1, separated contacts and those past the count ignored)."""
    from kernels.contact_cost import launch_contact_forces, launch_joint_q

    n, h, nq, coords = 3, 4, 5, 6
    q = rng.normal(size=(n, h, nq)).astype(np.float32)
    source = np.array([0, 2, -1, 4, 1, 3], np.int32)
    scale = rng.uniform(0.5, 2.0, coords).astype(np.float32)
    offset = rng.normal(size=coords).astype(np.float32)
    joint_q = wp.zeros(n * h * coords, dtype=wp.float32, device="cpu")
    as_wp = lambda a, dtype: wp.array(a, dtype=dtype, device="cpu")  # noqa: E731
    launch_joint_q(as_wp(source, wp.int32), as_wp(scale, wp.float32), as_wp(offset, wp.float32),
                   as_wp(q, wp.float32), joint_q, "cpu")  # fmt: skip
    expected = np.where(source >= 0, scale * q.reshape(n * h, nq)[:, np.maximum(source, 0)] + offset, offset)
    np.testing.assert_allclose(joint_q.numpy().reshape(n * h, coords), expected, rtol=1e-6, atol=1e-6)

    worlds, contacts, stiffness, alpha = n * h, 40, 1.0e4, 0.3
    shape_world = np.concatenate([np.arange(worlds), [-1, -1]]).astype(np.int32)  # robot shapes, 2 obstacles
    shape0 = rng.integers(0, worlds, contacts).astype(np.int32)
    shape1 = rng.integers(worlds, worlds + 2, contacts).astype(np.int32)
    swap = rng.random(contacts) < 0.5
    shape0[swap], shape1[swap] = shape1[swap], shape0[swap].copy()
    distance = rng.normal(0.0, 0.01, contacts)
    count = 33  # contacts past it are stale
    force = wp.zeros((n, h), dtype=float, device="cpu")
    cost = wp.zeros((n, h), dtype=float, device="cpu")
    launch_contact_forces(as_wp(shape_world, wp.int32), stiffness, alpha, as_wp([count], wp.int32),
                          as_wp(shape0, wp.int32), as_wp(shape1, wp.int32), as_wp(distance, float),
                          force, cost, "cpu")  # fmt: skip
    reference = np.zeros(worlds)
    for c in range(count):
        world = max(shape_world[shape0[c]], shape_world[shape1[c]])
        reference[world] += stiffness * max(0.0, -distance[c])
    assert reference.max() > 0
    np.testing.assert_allclose(force.numpy().ravel(), reference, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cost.numpy().ravel(), alpha * reference, rtol=1e-5, atol=1e-6)


def test_an_overflowed_buffer_grows_and_then_matches_a_large_one():
    """One contact per state cannot hold the hand sunk 4 cm into a box: the cost drops contacts and
    says so; ``grow_if_overflowed`` doubles the buffer until the cost equals that of a buffer of 64
    per state (the reference), and then leaves it."""
    robot = load_robot("panda")
    start, states = _descent(robot, np.linspace(0.03, 0.04, 3))
    top = _lowest_point(robot, states[0], start[:2, 3]) + 0.03
    box = _box([start[0, 3], start[1, 3], top - 0.1], [0.14, 0.14, 0.2])
    q = wp.array(states[None].astype(np.float32), dtype=wp.float32)
    reference = ContactForceCost(robot, [box], 1, len(states), "cpu", contacts_per_state=64)
    expected = reference.evaluate(q).numpy().copy()
    assert not reference.overflowed() and reference.contact_count() > 2 * len(states)
    cost = ContactForceCost(robot, [box], 1, len(states), "cpu", contacts_per_state=1)
    first = cost.evaluate(q).numpy().copy()
    assert cost.overflowed() and np.all(first <= expected * (1 + 1e-5)) and first.sum() < expected.sum()
    grown = 0
    while cost.grow_if_overflowed(limit=64):
        grown += 1
        cost.evaluate(q)
    assert grown >= 1 and not cost.overflowed() and cost.contacts_per_state <= 64
    np.testing.assert_allclose(cost.evaluate(q).numpy(), expected, rtol=1e-5)
    assert not cost.grow_if_overflowed(limit=64)


def test_dropped_triangle_pairs_are_detected_and_the_grown_buffer_matches_a_large_one():
    """A non-convex obstacle (two overlapping boxes as one mesh) collides triangle by triangle; a
    triangle-pair buffer of 1 per state drops pairs (Newton only prints a warning), so the cost is
    too small. ``overflowed`` says so, and ``grow_if_overflowed`` doubles the buffer until the cost
    equals that of a buffer of 4096 pairs per state."""
    robot = load_robot("panda")
    start, states = _descent(robot, np.linspace(0.0, 0.04, 4))
    top = _lowest_point(robot, states[0], start[:2, 3]) - 0.005
    a = trimesh.creation.box(extents=[0.14, 0.14, 0.2])
    a.apply_translation([start[0, 3], start[1, 3], top - 0.1])
    b = trimesh.creation.box(extents=[0.3, 0.05, 0.1])
    b.apply_translation([start[0, 3] + 0.1, start[1, 3], top - 0.15])
    both = trimesh.util.concatenate([a, b])
    mesh = (np.asarray(both.vertices), np.asarray(both.faces))
    q = wp.array(states[None].astype(np.float32), dtype=wp.float32)
    reference = ContactForceCost(robot, [mesh], 1, len(states), "cpu", triangle_pairs_per_state=4096)
    expected = reference.evaluate(q).numpy().copy()
    assert reference.obstacle_convex == [False]
    assert not reference.overflowed() and expected[0, 1:].min() > 0 and expected[0, 0] == 0
    cost = ContactForceCost(robot, [mesh], 1, len(states), "cpu", triangle_pairs_per_state=1)
    first = cost.evaluate(q).numpy().copy()
    assert cost.triangle_buffer_overflowed() and cost.overflowed() and not cost.contact_buffer_full()
    assert np.all(first <= expected * (1 + 1e-5)) and first.sum() < 0.99 * expected.sum()
    grown = 0
    while cost.grow_if_overflowed(triangle_limit=4096):
        grown += 1
        cost.evaluate(q)
    assert grown >= 1 and not cost.overflowed() and 1 < cost.triangle_pairs_per_state <= 4096
    assert cost.contacts_per_state == 32  # only the buffer that overflowed grew
    np.testing.assert_allclose(cost.evaluate(q).numpy(), expected, rtol=1e-5)
    assert not cost.grow_if_overflowed(triangle_limit=4096)
