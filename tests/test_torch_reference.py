"""The PyTorch reference of benchmarks/ computes what the Flax model computes, so the speed
comparison is between frameworks, not between two different networks."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402

from benchmarks import torch_ltdt as R  # noqa: E402
from conftest import random_dataset  # noqa: E402
from ltdt_jax import model as M  # noqa: E402
from ltdt_jax import train_step as T  # noqa: E402
from ltdt_jax.config import ModelConfig, TrainConfig  # noqa: E402

CONFIGS = {
    "vector": dict(state_shape=(5,), action_heads=(4,)),
    "multi_head_state_readout": dict(state_shape=(5,), action_heads=(7, 3), readout="state", n_heads=2),
    "mlp_gelu_bce": dict(state_shape=(5,), action_heads=(4,), state_encoder="mlp", activation="gelu", loss="bce_onehot"),
    "obs_text": dict(state_shape=(3,), action_heads=(6, 5, 4), obs_text=True),
    "tiles_cnn": dict(state_shape=(3, 3), action_heads=(10,), state_encoder="tiles", cnn_channels=(4, 8), cnn_hidden=16),
    "continuous": dict(state_shape=(5,), continuous_action_dim=2),
}


def setup(name, B=6, seed=0):
    cfg = ModelConfig(lang_dim=12, embed_dim=16, n_layers=2, context_len=4, max_timestep=30, dropout=0.0,
                      **{"n_heads": 1, **CONFIGS[name]})
    rng = np.random.default_rng(seed)
    batch, stats = M.dummy_inputs(cfg, B, num_tiles=5)  # init_params assumes 32 px tiles
    batch = {k: np.asarray(v) for k, v in batch.items()}
    for k in ("task", "lang", "rtg", "obs_text"):
        if k in batch:
            batch[k] = rng.normal(size=batch[k].shape).astype(np.float32)
    if cfg.state_encoder == "tiles":
        batch["states"] = rng.integers(0, 5, batch["states"].shape).astype(np.int32)
        image = stats["mean"].shape
        stats = {"atlas": rng.integers(0, 256, (5, 32, 32, 3)).astype(np.uint8),
                 "mean": rng.uniform(50, 150, image).astype(np.float32),
                 "std": rng.uniform(20, 60, image).astype(np.float32)}
    else:
        batch["states"] = rng.normal(size=batch["states"].shape).astype(np.float32)
        stats = {"mean": rng.normal(size=cfg.state_shape).astype(np.float32),
                 "std": rng.uniform(0.5, 2, cfg.state_shape).astype(np.float32)}
    if cfg.action_heads:
        batch["actions"] = np.stack([rng.integers(0, n, (B, cfg.context_len)) for n in cfg.action_heads], -1).astype(np.int32)
    else:
        batch["actions"] = rng.normal(size=batch["actions"].shape).astype(np.float32)
    batch["timesteps"] = rng.integers(0, 40, (B, cfg.context_len)).astype(np.int32)  # some past the table
    batch["mask"] = np.arange(cfg.context_len)[None] >= rng.integers(0, cfg.context_len, B)[:, None]  # left padding
    params = M.init_params(jax.random.key(seed), cfg)
    # Non-zero biases, so that a bias copied to the wrong place shows.
    params = jax.tree_util.tree_map_with_path(
        lambda path, x: x + 0.1 * jax.random.normal(jax.random.key(len(str(path))), x.shape)
        if "bias" in str(path[-1]) else x, params)
    image_shape = None if cfg.state_encoder != "tiles" else stats["mean"].shape
    torch_model = R.TorchLTDT(cfg, image_shape=image_shape)
    R.load_flax_params(torch_model, params)
    return cfg, params, batch, stats, torch_model


def flax_outputs_and_loss(cfg, params, batch, stats):
    # Not jitted: ltdt_jax.model.apply cannot be traced with several action heads yet (its head
    # split converts a traced cumsum to int); the equality here does not depend on jit.
    batch = {k: jnp.asarray(v) for k, v in batch.items()}
    outputs = M.apply(params, cfg, batch, {k: jnp.asarray(v) for k, v in stats.items()})
    return outputs, M.action_loss(cfg, outputs, batch)


def flax_grads(cfg, params, batch, stats):
    return jax.jit(jax.grad(lambda p, b, s: M.action_loss(cfg, M.apply(p, cfg, b, s), b)))(params, batch, stats)


# The presets' cases by default; the other encoders, activations and losses with -m slow.
FAST = ("vector", "multi_head_state_readout")  # the default suite's; the CNNs compile for long
CASES = [name if name in FAST else pytest.param(name, marks=pytest.mark.slow) for name in CONFIGS]


@pytest.mark.parametrize("name", CASES)
def test_same_weights_and_batch_give_the_same_loss_and_outputs(name):
    cfg, params, batch, stats, torch_model = setup(name)
    assert R.count_params(torch_model) == M.count_params(params) + cfg.embed_dim * cfg.n_layers  # + key biases
    torch_model.eval()
    tb, ts = R.torch_batch(batch), R.torch_stats(stats)
    with torch.no_grad():
        out = torch_model(tb, ts)
        loss_t = float(R.action_loss(cfg, out, tb))
    ref, loss_j = flax_outputs_and_loss(cfg, params, batch, stats)
    if cfg.action_heads:
        for a, b in zip(out["logits"], ref["logits"]):
            np.testing.assert_allclose(a.numpy(), np.asarray(b), rtol=1e-4, atol=1e-4)
    else:
        np.testing.assert_allclose(out["action"].numpy(), np.asarray(ref["action"]), rtol=1e-4, atol=1e-4)
    assert loss_t == pytest.approx(float(loss_j), rel=1e-5, abs=1e-6)
    assert loss_t > 0.1  # a real loss, not a degenerate zero


@pytest.mark.parametrize("name", ["vector", pytest.param("tiles_cnn", marks=pytest.mark.slow)])
def test_one_optimiser_step_gives_the_same_parameters(name):
    cfg, params, batch, stats, torch_model = setup(name)
    train_cfg = TrainConfig(learning_rate=1e-2, weight_decay=0.1, grad_clip=0.05, warmup_steps=3, num_steps=10)
    # ltdt_jax: grads, clip, AdamW at the schedule's step 0.
    grads = flax_grads(cfg, params, batch, stats)
    opt = T.make_optimizer(train_cfg)
    new_params = jax.jit(lambda p, g: optax.apply_updates(p, opt.update(g, opt.init(p), p)[0]))(params, grads)
    expected = R.TorchLTDT(cfg, image_shape=stats["mean"].shape if cfg.state_encoder == "tiles" else None)
    R.load_flax_params(expected, new_params)
    # torch: the reference train step (dropout is 0, so train mode changes nothing).
    optimizer, scheduler = R.make_optimizer(torch_model, train_cfg)
    R.train_step(torch_model, optimizer, scheduler, R.torch_batch(batch), R.torch_stats(stats), train_cfg)
    assert scheduler.get_last_lr()[0] == pytest.approx(float(T.learning_rate_schedule(train_cfg)(1)))
    lr0 = float(T.learning_rate_schedule(train_cfg)(0))
    for (name_, got), want in zip(torch_model.named_parameters(), expected.parameters()):
        if name_.endswith("c_attn.bias"):  # the key bias is free in torch and absent in Flax
            C = cfg.embed_dim
            got, want = torch.cat([got[:C], got[2 * C:]]), torch.cat([want[:C], want[2 * C:]])
        # Adam's first step moves each weight by about lr; agree to a small part of that.
        np.testing.assert_allclose(got.detach().numpy(), want.detach().numpy(), atol=lr0 * 0.02, rtol=0,
                                   err_msg=name_)


def test_reference_sampler_draws_valid_left_padded_windows():
    ds = random_dataset(num_traj=6, max_len=9, state_shape=(3,), action_heads=(4,), lang_dim=8)
    sampler = R.ReferenceSampler(ds, context_len=4, return_scale=2.0, seed=0)
    batch = sampler.sample(300)
    mask = batch["mask"].numpy()
    assert np.all(np.diff(mask.astype(int), axis=1) >= 0) and mask[:, -1].all()
    rtg_table = T.to_device(ds, 2.0).rtg
    states, ts, rtg, lang = (batch[k].numpy() for k in ("states", "timesteps", "rtg", "lang"))
    for b in range(40):
        real = np.flatnonzero(mask[b])
        rows = [i for i in range(ds.num_trajectories) if np.allclose(ds.states[i, ts[b, real]], states[b, real])]
        assert rows, "window comes from no trajectory"
        i = rows[0]
        np.testing.assert_allclose(rtg[b, real], np.asarray(rtg_table)[i, ts[b, real]], rtol=1e-5)
        np.testing.assert_allclose(lang[b, real], ds.lang_table[ds.lang_ids[i, ts[b, real]]])
    assert np.all(states[~mask] == 0) and np.all(lang[~mask] == 0)


def test_reference_get_action_matches_the_last_step_of_a_full_forward():
    cfg, params, batch, stats, torch_model = setup("vector", B=1)
    torch_model.eval()
    K = cfg.context_len
    n = 3  # an episode 3 steps in: the window is left-padded by K - 3
    history = {"states": list(batch["states"][0, :n]), "actions": list(batch["actions"][0, :n]),
               "rtg": list(batch["rtg"][0, :n]), "lang": list(batch["lang"][0, :n]),
               "timesteps": list(np.arange(n))}
    logits = R.get_action(torch_model, history, batch["task"][0], R.torch_stats(stats))
    padded = {k: np.concatenate([np.zeros((1, K - n, *v.shape[2:]), v.dtype), v[:, :n]], 1)
              for k, v in batch.items() if k not in ("task", "mask", "timesteps")}
    padded.update(task=batch["task"], timesteps=np.concatenate([np.zeros((1, K - n), np.int32), np.arange(n)[None]], 1),
                  mask=(np.arange(K) >= K - n)[None])
    ref = flax_outputs_and_loss(cfg, params, padded, stats)[0]["logits"][0][0, -1]
    np.testing.assert_allclose(logits[0], np.asarray(ref), rtol=1e-4, atol=1e-5)
