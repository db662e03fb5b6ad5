"""The bin beside the robot (issue 33): a body the third-person camera and videos show, out of both observation
cameras, and where an object carried out and released at home comes to rest."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import dreamgrasp_env  # noqa: F401
from agents.registry import make_agent
from dreamgrasp_env.envs.shelf_env import third_person_camera
from dreamgrasp_env.sim.bin import hand_at_home
from dreamgrasp_env.sim.camera import render


def _in_bin(u, body: int) -> bool:
    """The body touches the bin and not the floor, its centre of mass over the bin's opening (lying, standing
    or leaning in it; an AABB would not do: a turned object's AABB reaches below it)."""
    c = u.sim.client
    com = np.array(c.getBasePositionAndOrientation(body)[0])
    (x0, y0, _), (x1, y1, _) = u.bin.opening
    on_bin = bool(c.getContactPoints(bodyA=body, bodyB=u.bin.body_id))
    on_floor = bool(c.getContactPoints(bodyA=body, bodyB=u.plane))
    return bool(x0 <= com[0] <= x1 and y0 <= com[1] <= y1 and on_bin and not on_floor)


def _views(env) -> list[np.ndarray]:
    u = env.unwrapped
    return [render(u.sim.client, cam, lighting=u.lighting) for cam in u.cameras]


@pytest.mark.parametrize(
    ("env_id", "split", "seeds"),
    [("DreamGrasp/ShelfDeclutter-v1", "test", (0, 1, 2)), ("DreamGrasp/TargetRetrieval-v1", "hard", (0,))],
)
def test_the_bin_is_in_the_third_person_view_and_in_no_observation_camera(env_id, split, seeds) -> None:
    env = gym.make(env_id, image_size=128, object_split=split, render_mode="rgb_array")
    u = env.unwrapped
    for seed in seeds:
        env.reset(seed=seed)
        with_bin = _views(env)
        assert not any((v.body_ids == u.bin.body_id).any() for v in with_bin)
        third = render(u.sim.client, third_person_camera(), lighting=u.lighting).body_ids
        assert (third == u.bin.body_id).sum() > 2000  # in plain view
        u.sim.client.removeBody(u.bin.body_id)
        without = _views(env)
        for a, b in zip(with_bin, without, strict=True):  # bit for bit: the observation does not know the bin
            assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    env.close()


def test_the_bins_opening_is_under_the_hand_at_home_with_room_for_the_longest_object() -> None:
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", image_size=32)
    u = env.unwrapped
    lo, hi = u.bin.opening
    hand = np.array(hand_at_home())
    longest = max(float(np.max(u.library.asset(n).mesh.extents)) for n in u.library.names("all"))
    assert np.all(lo[:2] < hand[:2]) and np.all(hand[:2] < hi[:2]) and hi[2] < hand[2] - 0.3
    assert min(hi[:2] - lo[:2]) > longest + 0.05
    env.close()


@pytest.mark.parametrize("turn", ["lying along x", "lying along y", "hanging"])
def test_the_longest_object_dropped_from_under_the_hand_at_home_rests_in_the_bin(turn: str) -> None:
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32)
    u = env.unwrapped
    env.reset(seed=0, options={"objects": ["wine_glass/02"]})  # 26 cm, the library's longest
    (obj,) = u.objects.values()
    c = u.sim.client
    rot = {
        "lying along x": Rotation.from_euler("y", 90, degrees=True),
        "lying along y": Rotation.from_euler("x", 90, degrees=True),
    }
    q = rot.get(turn, Rotation.identity())
    lo, hi = c.getAABB(obj.body)
    com = np.array(c.getBasePositionAndOrientation(obj.body)[0])
    reach = q.apply(np.array(lo) - com), q.apply(np.array(hi) - com)
    top = max(reach[0][2], reach[1][2])
    x, y, z = hand_at_home()
    c.resetBasePositionAndOrientation(obj.body, [x, y, z - 0.015 - top], q.as_quat().tolist())  # under the fingertips
    for _ in range(960):  # 4 s
        c.stepSimulation()
    speed = np.linalg.norm(c.getBaseVelocity(obj.body)[0])
    assert _in_bin(u, obj.body) and speed < 0.01, (turn, c.getAABB(obj.body), speed)  # at rest in the bin
    env.close()


def test_an_oracle_declutter_step_drops_the_object_into_the_bin_before_it_is_removed() -> None:
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=128)
    u = env.unwrapped
    obs, info = env.reset(seed=3)
    agent = make_agent("oracle", env, seed=3)
    agent.reset(obs, info)
    rests = []
    execute = u.executor.execute

    def watched(*args, **kwargs):
        out = execute(*args, **kwargs)
        if out.grasped is not None:  # released and the arm back home: where did the object land?
            rests.append(_in_bin(u, out.grasped))
        return out

    u.executor.execute = watched
    obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
    assert info["is_success"] and info["reason"] is None and rests == [True]
    assert len(info["removed"]) == 1 and not u.ground_truth().instances  # counted out and gone from the scene
    env.close()


def test_the_env_plans_its_moves_clear_of_the_bin() -> None:
    """The executor's IK and free moves keep clear of the bin's walls (a move from home to a low pre-grasp once
    swung the forearm onto the rim by the base, declutter-4-hard-dev seed 7), and the fixed base stands far
    enough from the bin that a detour's clearance (`DETOUR_CLEARANCE`) can be kept at all."""
    from dreamgrasp_env.sim.free_motion import DETOUR_CLEARANCE
    from dreamgrasp_env.sim.panda import HOME_Q

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", image_size=32)
    kin = env.unwrapped.kin
    try:
        wall = next(b for b in env.unwrapped.bin.boxes if b.name == "bin/inner")  # the wall on the base's side
        down = Rotation.from_euler("xz", [180, 90], degrees=True).as_quat()  # pointing down, fingers along the wall
        q = kin.solve_ik(np.array([wall.center[0], wall.center[1], 0.05]), down, avoid_obstacles=False).q
        assert q is not None and kin.in_collision(q)  # the hand on the wall's rim
        assert not kin.in_collision(HOME_Q, margin=DETOUR_CLEARANCE + 0.01)
    finally:
        env.close()
