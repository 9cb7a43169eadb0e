"""The symbolic view and the sprite atlas: images put together from tile ids equal the package's
own 96x96x3 rendering of the agent's view."""
import numpy as np
import pytest

from envs.homegrid.perturbed import PerturbedExpert
from envs.homegrid.env import HomeGridEnv
from envs.homegrid.render import IMAGE_SHAPE, render_view, sprite_atlas
from envs.homegrid.tiles import FLOOR_KINDS, NUM_TILES, TILES, VOID, WALL
from envs.homegrid.world import BIN_STATES, GRASP, BinSpec, Layout, Task

with __import__("contextlib").redirect_stderr(__import__("io").StringIO()):
    from homegrid.base import Grid


def test_vocabulary_and_atlas_shape():
    assert NUM_TILES == 174 and len(FLOOR_KINDS) == 17 and TILES[VOID] == ("void",) and TILES[WALL] == ("wall",)
    atlas = sprite_atlas()
    assert atlas.shape == (NUM_TILES, 32, 32, 3) and atlas.dtype == np.uint8
    assert sprite_atlas() is atlas and not atlas.flags.writeable  # cached, read-only
    assert len({a.tobytes() for a in atlas}) > 150  # almost every id is a distinct picture


def _compare_along_rollouts(env, policy, seeds, rng):
    frames = 0
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        policy.reset(rng)
        while True:
            expected = env.package_frame()
            assert np.array_equal(render_view(obs), expected), (seed, env.steps, obs)
            frames += 1
            obs, _, terminated, truncated, info = env.step(policy.act(env, info, rng))
            if terminated or truncated:
                assert np.array_equal(render_view(obs), env.package_frame())
                break
    return frames


def test_render_view_equals_the_package_rendering():
    sprite_atlas()
    Grid.tile_cache.clear()  # the package renders its own tiles from scratch below
    env = HomeGridEnv(expert_length=False)
    rng = np.random.default_rng(0)
    # A noisy agent visits many cells, facings and carried objects; bins get broken and opened.
    frames = _compare_along_rollouts(env, PerturbedExpert(noise_range=(0.3, 0.5)), range(40), rng)
    assert frames > 500


def test_render_view_covers_bins_in_every_state_and_a_batch():
    bins = tuple(BinSpec(name, cell, "pedal", state=state) for name, cell, state in
                 zip(("recycling bin", "trash bin", "compost bin"), ((1, 9), (12, 10), (11, 1)), BIN_STATES))
    env = HomeGridEnv(expert_length=False)
    views = []
    for agent_pos, agent_dir in (((1, 8), 1), ((12, 9), 1), ((11, 2), 3), ((2, 9), 2)):
        layout = Layout(Task("find", "bottle"), bins, {"bottle": (2, 10)}, agent_pos, agent_dir, carrying="plates")
        obs, _ = env.reset(options={"layout": layout})
        assert np.array_equal(render_view(obs), env.package_frame())
        views.append(obs)
        obs, _, _, _, _ = env.step(GRASP)
        assert np.array_equal(render_view(obs), env.package_frame())
    batch = np.stack(views).reshape(2, 2, 3, 3)
    images = render_view(batch)
    assert images.shape == (2, 2, *IMAGE_SHAPE)
    assert np.array_equal(images[1, 0], render_view(views[2]))


def test_render_view_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        render_view(np.zeros((3, 4), np.uint8))
    with pytest.raises(ValueError, match="tile ids"):
        render_view(np.full((3, 3), NUM_TILES))
