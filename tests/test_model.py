"""Behaviour of the LTDT network: causality, padding, readout position, heads, overfitting."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ltdt_jax import model as M
from ltdt_jax.config import ModelConfig, make_configs


def make(readout="language", heads=(4,), **kw):
    cfg = ModelConfig(state_shape=(3,), action_heads=heads, lang_dim=8, embed_dim=32, n_layers=2,
                      n_heads=2, context_len=5, max_timestep=20, dropout=0.0, readout=readout, **kw)
    params = M.init_params(jax.random.key(0), cfg)
    return cfg, params


def random_batch(cfg, B=2, seed=0):
    batch, stats = M.dummy_inputs(cfg, B)
    rng = np.random.default_rng(seed)
    out = {}
    for k, v in batch.items():
        if k == "actions":
            out[k] = jnp.asarray(rng.integers(0, min(cfg.action_heads), v.shape), jnp.int32)
        elif k == "timesteps":
            out[k] = jnp.asarray(np.broadcast_to(np.arange(cfg.context_len) + 3, v.shape), jnp.int32)
        elif k == "mask":
            out[k] = v
        else:
            out[k] = jnp.asarray(rng.normal(size=v.shape), v.dtype)
    return out, stats


def logits(cfg, params, batch, stats):
    return np.concatenate([np.asarray(l) for l in M.apply(params, cfg, batch, stats)["logits"]], -1)


def perturb(batch, field, step, seed=1):
    """The batch with ``field`` at window step ``step`` replaced by other values."""
    out = dict(batch)
    arr = np.array(batch[field])
    rng = np.random.default_rng(seed)
    if field == "actions":
        arr[:, step] = (arr[:, step] + 1) % 4
    else:
        arr[:, step] = rng.normal(size=arr[:, step].shape) * 5
    out[field] = jnp.asarray(arr)
    return out


@pytest.mark.parametrize("readout", ["language", "state"])
@pytest.mark.parametrize("field", ["rtg", "states", "lang", "actions"])
def test_causality_later_tokens_never_change_earlier_outputs(readout, field):
    cfg, params = make(readout)
    batch, stats = random_batch(cfg)
    base = logits(cfg, params, batch, stats)
    step = 2
    changed = logits(cfg, params, perturb(batch, field, step), stats)
    diff = np.abs(changed - base).max(axis=(0, 2))  # [K]
    assert np.all(diff[:step] == 0), f"{field} at step {step} leaked into earlier steps: {diff}"
    # The action token always comes after the readout of its own step.
    if field == "actions":
        assert diff[step] == 0
    assert diff[step + 1:].max() > 0, "later steps should depend on earlier tokens"


def test_task_token_conditions_every_step():
    cfg, params = make()
    batch, stats = random_batch(cfg)
    other = dict(batch, task=batch["task"] + 3.0)
    diff = np.abs(logits(cfg, params, other, stats) - logits(cfg, params, batch, stats)).max(axis=(0, 2))
    assert np.all(diff > 0)


def test_readout_position_decides_whether_the_current_feedback_is_seen():
    for readout, expect_change in (("language", True), ("state", False)):
        cfg, params = make(readout)
        batch, stats = random_batch(cfg)
        step = 3
        diff = np.abs(logits(cfg, params, perturb(batch, "lang", step), stats)
                      - logits(cfg, params, batch, stats)).max(axis=(0, 2))
        assert (diff[step] > 0) == expect_change, (readout, diff)


def test_padding_content_never_matters():
    cfg, params = make()
    batch, stats = random_batch(cfg)
    mask = np.ones((2, cfg.context_len), bool)
    mask[0, :2] = False  # left padding of 2 steps in row 0, 1 step in row 1
    mask[1, :1] = False
    batch["mask"] = jnp.asarray(mask)
    base = logits(cfg, params, batch, stats)
    noisy = dict(batch)
    rng = np.random.default_rng(5)
    for field in ("rtg", "states", "lang", "obs_text"):
        if field in batch:
            arr = np.array(batch[field])
            arr[~mask] = rng.normal(size=arr[~mask].shape) * 10
            noisy[field] = jnp.asarray(arr)
    acts = np.array(batch["actions"])
    acts[~mask] = 3
    noisy["actions"] = jnp.asarray(acts)
    out = logits(cfg, params, noisy, stats)
    np.testing.assert_allclose(out[mask], base[mask], rtol=1e-5, atol=1e-6)


def test_loss_ignores_padded_steps():
    cfg, params = make()
    batch, stats = random_batch(cfg)
    mask = np.ones((2, cfg.context_len), bool)
    mask[:, :2] = False
    batch["mask"] = jnp.asarray(mask)
    outputs = M.apply(params, cfg, batch, stats)
    loss = M.action_loss(cfg, outputs, batch)
    acts = np.array(batch["actions"])
    acts[:, :2] = (acts[:, :2] + 1) % 4
    other = dict(batch, actions=jnp.asarray(acts))
    # Changing padded targets (and, via causality, nothing real) leaves the loss unchanged.
    assert float(M.action_loss(cfg, M.apply(params, cfg, other, stats), other)) == pytest.approx(float(loss), rel=1e-6)


def test_multi_discrete_heads_and_bce_loss():
    cfg, params = make(heads=(4, 3, 5), loss="bce_onehot")
    batch, stats = random_batch(cfg)
    out = jax.jit(lambda p, b: M.apply(p, cfg, b, stats)["logits"])(params, batch)  # static splits
    assert [l.shape for l in out] == [(2, 5, 4), (2, 5, 3), (2, 5, 5)]
    assert np.isfinite(float(M.action_loss(cfg, M.apply(params, cfg, batch, stats), batch)))


def test_continuous_head_mse():
    cfg = ModelConfig(state_shape=(3,), continuous_action_dim=2, lang_dim=8, embed_dim=16, n_layers=1,
                      context_len=3, dropout=0.0)
    params = M.init_params(jax.random.key(1), cfg)
    batch, stats = M.dummy_inputs(cfg, 2)
    out = M.apply(params, cfg, batch, stats)
    assert out["action"].shape == (2, 3, 2)


def test_tiles_encoder_renders_the_atlas():
    atlas = np.random.default_rng(0).integers(0, 255, (4, 2, 2, 3)).astype(np.uint8)
    ids = np.array([[[0, 1], [2, 3]]])
    image = np.asarray(M.render_tiles(jnp.asarray(ids), jnp.asarray(atlas)))
    assert image.shape == (1, 4, 4, 3)
    np.testing.assert_array_equal(image[0, :2, 2:], atlas[1])
    np.testing.assert_array_equal(image[0, 2:, :2], atlas[2])


def test_homegrid_preset_size_is_near_the_paper_checkpoint():
    cfg, _ = make_configs("homegrid", state_shape=(3, 3), action_heads=(10,), lang_dim=384, max_timestep=100)
    params = jax.eval_shape(lambda key: M.init_params(key, cfg), jax.random.key(0))  # shapes only, no compute
    megabytes = M.count_params(params) * 4 / 1e6
    assert 10.0 < megabytes < 14.0  # paper: 12.191 MB


def test_tiny_batch_overfits():
    cfg, params = make()
    batch, stats = random_batch(cfg, B=4)
    opt = optax.adam(3e-3)
    opt_state = opt.init(params)

    @jax.jit
    def step(params, opt_state):
        loss, grads = jax.value_and_grad(lambda p: M.action_loss(cfg, M.apply(p, cfg, batch, stats), batch))(params)
        updates, opt_state = opt.update(grads, opt_state)
        return optax.apply_updates(params, updates), opt_state, loss

    first = None
    for _ in range(300):
        params, opt_state, loss = step(params, opt_state)
        first = first if first is not None else float(loss)
    assert float(loss) < 0.05 < first


def test_bad_config_is_refused_with_a_reason():
    with pytest.raises(ValueError, match="readout"):
        ModelConfig(state_shape=(3,), action_heads=(4,), readout="action")
    with pytest.raises(ValueError, match="divisible"):
        ModelConfig(state_shape=(3,), action_heads=(4,), embed_dim=30, n_heads=4)
    with pytest.raises(ValueError, match="unknown preset"):
        make_configs("nope", state_shape=(3,), action_heads=(4,), lang_dim=8, max_timestep=10)


def test_silence_padding_attends_padded_steps_as_silence():
    """pad_language="silence" (the official Messenger/MetaWorld code): padded steps are attended,
    with the silence embedding as their language whatever the batch holds there."""
    cfg, params = make(pad_language="silence")
    batch, stats = random_batch(cfg)
    mask = np.ones((2, cfg.context_len), bool)
    mask[0, :2] = False
    batch["mask"] = jnp.asarray(mask)
    stats = dict(stats, empty_lang=jnp.asarray(np.random.default_rng(3).normal(size=cfg.lang_dim), jnp.float32))
    base = logits(cfg, params, batch, stats)
    # the language the batch carries at padding is replaced by the silence embedding ...
    noisy = dict(batch)
    lang = np.array(batch["lang"])
    lang[~mask] = 10.0
    noisy["lang"] = jnp.asarray(lang)
    np.testing.assert_allclose(logits(cfg, params, noisy, stats)[mask], base[mask], rtol=1e-5, atol=1e-6)
    # ... which the real steps attend to: another silence embedding changes their outputs,
    other = dict(stats, empty_lang=stats["empty_lang"] + 1.0)
    assert not np.allclose(logits(cfg, params, batch, other)[0, 2:], base[0, 2:], atol=1e-4)
    # while a masked model of the same weights does not look at padding at all
    masked_cfg = dataclasses.replace(cfg, pad_language="masked")
    np.testing.assert_allclose(logits(masked_cfg, params, batch, stats)[0, 2:],
                               logits(masked_cfg, params, batch, other)[0, 2:], rtol=1e-5, atol=1e-6)
    # an unpadded row is the same either way
    np.testing.assert_allclose(logits(masked_cfg, params, batch, stats)[1], base[1], rtol=1e-5, atol=1e-6)


def test_silence_padding_needs_the_silence_embedding():
    cfg, params = make(pad_language="silence")
    batch, stats = random_batch(cfg)
    stats = {k: v for k, v in stats.items() if k != "empty_lang"}
    with pytest.raises(ValueError, match="empty_lang"):
        logits(cfg, params, batch, stats)


@pytest.mark.parametrize("shape", [(2, 96, 96, 3), (3, 7, 5, 2), (2, 6, 6, 16)])
def test_strided_conv_is_nn_conv_in_parameters_outputs_and_gradients(shape):
    """The CNN's im2col convolution: nn.Conv((3, 3), strides 2, SAME)'s parameters (so checkpoints
    of either load in both), its outputs and both gradients, at even and odd image sizes."""
    import flax.linen as nn

    x = jax.random.normal(jax.random.key(1), shape)
    ref, mine = nn.Conv(8, (3, 3), strides=(2, 2)), M.StridedConv(8)
    params = ref.init(jax.random.key(0), x)
    assert jax.tree.all(jax.tree.map(lambda a, b: a.shape == b.shape and bool((a == b).all()),
                                     params, mine.init(jax.random.key(0), x)))
    np.testing.assert_allclose(mine.apply(params, x), ref.apply(params, x), rtol=1e-5, atol=1e-5)

    def grads(module):
        return jax.grad(lambda p, x: jnp.sum(jnp.sin(module.apply(p, x))), argnums=(0, 1))(params, x)

    for got, want in zip(jax.tree.leaves(grads(mine)), jax.tree.leaves(grads(ref))):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("features,rows,use_bias", [(7, 13, True), (13, 7, True), (8, 8, False)])
def test_dense2d_is_nn_dense_in_parameters_outputs_and_gradients(features, rows, use_bias):
    """Dense2D's product with its own weight gradient (matmul_2d, whichever operand it transposes:
    the input when it is the narrower, else the output gradient): an nn.Dense named "dense"'s
    parameters and initial values, its outputs, and both gradients, under jit as training runs it."""
    import flax.linen as nn

    class Reference(nn.Module):
        @nn.compact
        def __call__(self, x):
            return nn.Dense(features, use_bias=use_bias, name="dense")(x.reshape(-1, x.shape[-1])).reshape(
                *x.shape[:-1], features)

    x = jax.random.normal(jax.random.key(1), (3, 5, rows))
    ref, mine = Reference(), M.Dense2D(features, use_bias=use_bias)
    params = ref.init(jax.random.key(0), x)
    assert jax.tree.all(jax.tree.map(lambda a, b: a.shape == b.shape and bool((a == b).all()),
                                     params, mine.init(jax.random.key(0), x)))
    np.testing.assert_allclose(mine.apply(params, x), ref.apply(params, x), rtol=1e-6, atol=1e-6)

    def grads(module):
        return jax.jit(jax.grad(lambda p, x: jnp.sum(jnp.sin(module.apply(p, x)) ** 2), argnums=(0, 1)))(params, x)

    for got, want in zip(jax.tree.leaves(grads(mine)), jax.tree.leaves(grads(ref))):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shape", [(400, 250), (3, 7, 11)])  # an even and an odd number of elements
def test_dropout_drops_at_its_rate_keeps_the_expectation_and_draws_fresh_masks(shape):
    """The model's Dropout (16 random bits per element): the fraction dropped is the rate (to
    2^-16 and sampling error), kept elements are scaled so each output's mean is its input, masks
    of two keys are independent, the gradient passes through kept elements only, and evaluation
    (deterministic) or rate 0 is the identity; the two elements drawn from one random word are
    independent too."""
    x = jax.random.uniform(jax.random.key(5), shape, minval=0.5, maxval=1.5)
    drop = M.Dropout(0.1)

    def run(key, x=x, module=drop):
        return module.apply({}, x, False, rngs={"dropout": key})

    assert (drop.apply({}, x, True) == x).all() and (run(jax.random.key(0), module=M.Dropout(0.0)) == x).all()
    masks = jnp.stack([run(jax.random.key(k)) != 0 for k in range(40)])  # [40, *shape]
    n = masks.size
    dropped = 1 - float(masks.mean())
    assert abs(dropped - 6554 / 65536) < 4 * np.sqrt(0.09 / n), dropped
    scale = 65536 / (65536 - 6554)
    kept = masks[0]
    np.testing.assert_allclose(run(jax.random.key(0))[kept], x[kept] * scale, rtol=1e-6)
    both = float((~masks[0] & ~masks[1]).mean())  # dropped under two keys: 0.01 if independent
    assert abs(both - 0.1 ** 2) < 4 * np.sqrt(0.01 * 0.99 / masks[0].size) + 1e-3, both
    assert not (masks[0] == masks[1]).all()
    flat = ~masks.reshape(40, -1)[:, : masks[0].size // 2 * 2]  # the two halves of each random word
    pairs = float((flat[:, 0::2] & flat[:, 1::2]).mean())
    assert abs(pairs - 0.1 ** 2) < 4 * np.sqrt(0.01 * 0.99 / (flat.size // 2)), pairs
    grad = jax.grad(lambda x: jnp.sum(run(jax.random.key(0), x)))(x)
    np.testing.assert_allclose(grad, jnp.where(kept, scale, 0.0), rtol=1e-6)
    with pytest.raises(ValueError, match="dropout rate 1.0"):
        run(jax.random.key(0), module=M.Dropout(1.0))
    with pytest.raises(ValueError, match=r"ModelConfig.dropout=1.0; give a rate in \[0, 1\)"):
        dataclasses.replace(make()[0], dropout=1.0)
