"""The PyTorch reference LTDT: the same network, trained and evaluated the way the official
PyTorch code's users run it. Benchmarks only: nothing in the package imports this file.

    model = TorchLTDT(model_cfg)                      # the Flax model's layers, in torch
    load_flax_params(model, params)                   # same weights, for the equality check
    optimizer, scheduler = make_optimizer(model, train_cfg)
    sampler = ReferenceSampler(dataset, context_len=K, return_scale=...)
    batch = sampler.sample(batch_size)                # a Python loop over windows, on the host
    loss = train_step(model, optimizer, scheduler, batch, stats, train_cfg)
    report = evaluate_reference(make_env, seeds, model, stats, ...)   # one episode at a time

What is the same as ``ltdt_jax.model``: the token order (task, then (R, s, l, a) per step), the
timestep embedding added to the step tokens, the embedding LayerNorm and dropout, GPT-2 pre-LN
blocks (attention and residual dropout, a 4H MLP), the causal mask with padded keys masked, the
readout token, the heads and the losses. With the same weights and batch both compute the same
loss (``tests/test_torch_reference.py``), so timing one against the other compares frameworks,
not models.

What is "reference style", as in the official code: eager execution; the training batch built
per window in a NumPy loop from a list of per-trajectory dicts (with per-step embeddings, the
official dataset layout) and moved to torch tensors; the return-to-go recomputed from the
window's start at every draw; evaluation one episode at a time with a batch-1 forward over the
last K steps, optionally re-encoding each step's feedback with Sentence-BERT.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ltdt_jax.config import ModelConfig, TrainConfig

# Flax's LayerNorm epsilon; GPT-2 uses 1e-5. Kept equal so that the losses agree to float precision.
LN_EPS = 1e-6


def _activation(name: str):
    # Flax's nn.gelu is the tanh approximation by default.
    return {"relu": F.relu, "gelu": lambda x: F.gelu(x, approximate="tanh")}[name]


class CausalSelfAttention(nn.Module):
    def __init__(self, cfg: ModelConfig, attention: str = "manual"):
        super().__init__()
        C = cfg.embed_dim
        self.n_heads, self.attention, self.dropout = cfg.n_heads, attention, cfg.dropout
        self.c_attn = nn.Linear(C, 3 * C)  # GPT-2: one projection to q, k, v
        self.c_proj = nn.Linear(C, C)
        self.attn_dropout = nn.Dropout(cfg.dropout)
        self.resid_dropout = nn.Dropout(cfg.dropout)

    def forward(self, x: torch.Tensor, attend: torch.Tensor) -> torch.Tensor:
        """x [B, T, C], attend [B, T, T] bool (query, key) -> [B, T, C]."""
        B, T, C = x.shape
        q, k, v = self.c_attn(x).split(C, dim=2)
        q, k, v = (t.view(B, T, self.n_heads, C // self.n_heads).transpose(1, 2) for t in (q, k, v))
        if self.attention == "sdpa":
            p = self.dropout if self.training else 0.0
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=attend[:, None], dropout_p=p)
        else:  # the official code's trajectory_gpt2: explicit scores, mask, softmax, dropout
            scores = (q @ k.transpose(-2, -1)) / math.sqrt(q.shape[-1])
            scores = scores.masked_fill(~attend[:, None], torch.finfo(scores.dtype).min)
            y = self.attn_dropout(F.softmax(scores, dim=-1)) @ v
        y = y.transpose(1, 2).reshape(B, T, C)
        return self.resid_dropout(self.c_proj(y))


class MLP(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.c_fc = nn.Linear(cfg.embed_dim, 4 * cfg.embed_dim)
        self.c_proj = nn.Linear(4 * cfg.embed_dim, cfg.embed_dim)
        self.act = _activation(cfg.activation)
        self.dropout = nn.Dropout(cfg.dropout)

    def forward(self, x):
        return self.dropout(self.c_proj(self.act(self.c_fc(x))))


class Block(nn.Module):
    """GPT-2 pre-LayerNorm block."""

    def __init__(self, cfg: ModelConfig, attention: str = "manual"):
        super().__init__()
        self.ln_1 = nn.LayerNorm(cfg.embed_dim, eps=LN_EPS)
        self.attn = CausalSelfAttention(cfg, attention)
        self.ln_2 = nn.LayerNorm(cfg.embed_dim, eps=LN_EPS)
        self.mlp = MLP(cfg)

    def forward(self, x, attend):
        x = x + self.attn(self.ln_1(x), attend)
        return x + self.mlp(self.ln_2(x))


def _same_padding(size: int, kernel: int = 3, stride: int = 2) -> tuple[int, int]:
    """TensorFlow/Flax "SAME" padding (low, high) of one spatial axis."""
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2


def cnn_feature_shape(cfg: ModelConfig, image_shape: Sequence[int]) -> tuple[int, int, int]:
    """(H, W, C) of the CNN's last feature map for images of ``image_shape`` (H, W, C)."""
    h, w = image_shape[0], image_shape[1]
    for _ in cfg.cnn_channels:
        h, w = -(-h // 2), -(-w // 2)
    return h, w, cfg.cnn_channels[-1]


class StateEncoder(nn.Module):
    """Normalised state [B, K, *S] -> [B, K, H]: Linear / MLP, or the CNN over images."""

    def __init__(self, cfg: ModelConfig, image_shape: Sequence[int] | None = None):
        super().__init__()
        self.cfg = cfg
        H = cfg.embed_dim
        if cfg.state_encoder in ("linear", "mlp"):
            d = int(np.prod(cfg.state_shape))
            if cfg.state_encoder == "mlp":
                self.hidden = nn.Linear(d, H)
            self.out = nn.Linear(H if cfg.state_encoder == "mlp" else d, H)
            return
        if image_shape is None:
            if cfg.state_encoder == "tiles":
                raise ValueError("a tiles state encoder needs image_shape=(V*P, W*P, 3), from the atlas")
            image_shape = cfg.state_shape
        self.image_shape = tuple(image_shape)
        channels = (self.image_shape[-1], *cfg.cnn_channels)
        self.convs = nn.ModuleList(nn.Conv2d(channels[i], channels[i + 1], 3, stride=2) for i in range(len(cfg.cnn_channels)))
        h, w, c = cnn_feature_shape(cfg, self.image_shape)
        self.cnn_dense = nn.Linear(h * w * c, cfg.cnn_hidden)
        self.out = nn.Linear(cfg.cnn_hidden, H)

    def forward(self, states: torch.Tensor, stats: Mapping[str, torch.Tensor]) -> torch.Tensor:
        cfg = self.cfg
        B, K = states.shape[:2]
        if cfg.state_encoder == "tiles":
            states = render_tiles(states, stats["atlas"])
        x = (states.float() - stats["mean"]) / stats["std"]
        act = _activation(cfg.activation)
        if cfg.state_encoder in ("linear", "mlp"):
            x = x.reshape(B, K, -1)
            if cfg.state_encoder == "mlp":
                x = act(self.hidden(x))
            return self.out(x)
        x = x.reshape(B * K, *x.shape[2:]).permute(0, 3, 1, 2)  # NHWC -> NCHW, torch's layout
        for conv in self.convs:
            (top, bottom), (left, right) = _same_padding(x.shape[2]), _same_padding(x.shape[3])
            x = F.relu(conv(F.pad(x, (left, right, top, bottom))))
        x = F.relu(self.cnn_dense(x.flatten(1)))
        return self.out(x).reshape(B, K, -1)


def render_tiles(tile_ids: torch.Tensor, atlas: torch.Tensor) -> torch.Tensor:
    """Tile-id views [..., V, W] -> images [..., V*P, W*P, 3] (the same gather as the Flax model)."""
    *lead, V, W = tile_ids.shape
    P = atlas.shape[1]
    tiles = atlas[tile_ids.long()]  # [..., V, W, P, P, 3]
    n = len(lead)
    tiles = tiles.permute(*range(n), n, n + 2, n + 1, n + 3, n + 4)
    return tiles.reshape(*lead, V * P, W * P, atlas.shape[-1])


class TorchLTDT(nn.Module):
    """The LTDT in eager PyTorch. ``forward(batch, stats)`` takes the batch dict of
    ``ltdt_jax.model`` (as torch tensors) and returns {"logits": [[B, K, n_h]...]} or
    {"action": [B, K, A]}."""

    def __init__(self, cfg: ModelConfig, image_shape: Sequence[int] | None = None, attention: str = "manual"):
        super().__init__()
        if attention not in ("manual", "sdpa"):
            raise ValueError(f"attention={attention!r}; choose 'manual' (the official code) or 'sdpa'")
        self.cfg = cfg
        H, D = cfg.embed_dim, cfg.lang_dim
        self.embed_timestep = nn.Embedding(cfg.max_timestep, H)
        self.embed_task = nn.Linear(D, H)
        self.embed_return = nn.Linear(1, H)
        self.embed_state = StateEncoder(cfg, image_shape)
        if cfg.obs_text:
            self.embed_obs_text = nn.Linear(D, H)
        self.embed_lang = nn.Linear(D, H)
        if cfg.action_heads:
            self.embed_action = nn.ModuleList(nn.Embedding(n, H) for n in cfg.action_heads)
            self.predict_action = nn.Linear(H, sum(cfg.action_heads))
        else:
            self.embed_action = nn.Linear(cfg.continuous_action_dim, H)
            self.predict_action = nn.Linear(H, cfg.continuous_action_dim)
        self.embed_ln = nn.LayerNorm(H, eps=LN_EPS)
        self.drop = nn.Dropout(cfg.dropout)
        self.blocks = nn.ModuleList(Block(cfg, attention) for _ in range(cfg.n_layers))
        self.ln_f = nn.LayerNorm(H, eps=LN_EPS)

    def forward(self, batch: Mapping[str, torch.Tensor], stats: Mapping[str, torch.Tensor]):
        cfg = self.cfg
        B, K = batch["mask"].shape
        H = cfg.embed_dim
        time = self.embed_timestep(batch["timesteps"].clamp(0, cfg.max_timestep - 1))  # [B, K, H]
        task = self.embed_task(batch["task"])[:, None]  # [B, 1, H]
        returns = self.embed_return(batch["rtg"][..., None])
        state = self.embed_state(batch["states"], stats)
        if cfg.obs_text:
            state = state + self.embed_obs_text(batch["obs_text"])
        lang = self.embed_lang(batch["lang"])
        if cfg.action_heads:
            actions = batch["actions"].clamp(min=0)
            action = sum(emb(actions[..., i]) for i, emb in enumerate(self.embed_action))
        else:
            action = self.embed_action(batch["actions"])
        # [B, K, 4, H] -> [B, 4K, H] as (R, s, l, a) per step, then the task token first.
        steps = torch.stack([returns, state, lang, action], dim=2) + time[:, :, None]
        x = torch.cat([task, steps.reshape(B, 4 * K, H)], dim=1)
        x = self.drop(self.embed_ln(x))

        valid = torch.cat([torch.ones(B, 1, dtype=torch.bool, device=x.device),
                           batch["mask"].repeat_interleave(4, dim=1)], dim=1)
        causal = torch.ones(4 * K + 1, 4 * K + 1, dtype=torch.bool, device=x.device).tril()
        attend = causal[None] & valid[:, None, :]  # [B, T, T]
        for block in self.blocks:
            x = block(x, attend)
        x = self.ln_f(x)

        offset = {"state": 2, "language": 3}[cfg.readout]
        readout = x[:, offset::4][:, :K]
        out = self.predict_action(readout)
        if cfg.action_heads:
            return {"logits": list(out.split(list(cfg.action_heads), dim=-1))}
        return {"action": out}


def action_loss(cfg: ModelConfig, outputs, batch) -> torch.Tensor:
    """Mean over real steps of the action loss, summed over heads (as ``ltdt_jax.model``)."""
    mask = batch["mask"].float()
    denom = mask.sum().clamp(min=1.0)
    if not cfg.action_heads:
        err = ((outputs["action"] - batch["actions"]) ** 2).mean(-1)
        return (err * mask).sum() / denom
    total = 0.0
    for i, logits in enumerate(outputs["logits"]):
        target = batch["actions"][..., i].clamp(min=0).long()
        if cfg.loss == "ce":
            per_step = F.cross_entropy(logits.flatten(0, 1), target.flatten(), reduction="none").view_as(mask)
        else:
            one_hot = F.one_hot(target, logits.shape[-1]).float()
            per_step = F.binary_cross_entropy_with_logits(logits, one_hot, reduction="none").mean(-1)
        total = total + (per_step * mask).sum() / denom
    return total


def lr_factor(train_cfg: TrainConfig) -> Callable[[int], float]:
    """The LambdaLR factor of ``ltdt_jax.train_step.learning_rate_schedule`` (lr = factor * base)."""
    cfg = train_cfg

    def factor(step: int) -> float:
        warm = min((step + 1) / max(cfg.warmup_steps, 1), 1.0) if cfg.warmup_steps else 1.0
        if cfg.schedule == "constant" or step < cfg.warmup_steps:
            return warm
        span = max(cfg.num_steps - cfg.warmup_steps, 1)
        progress = min(max((step - cfg.warmup_steps) / span, 0.0), 1.0)
        lo = cfg.min_learning_rate / cfg.learning_rate
        return lo + 0.5 * (1 - lo) * (1 + math.cos(math.pi * progress))

    return factor


def make_optimizer(model: nn.Module, train_cfg: TrainConfig):
    """AdamW on every parameter (as optax.adamw) with a per-step LambdaLR schedule."""
    optimizer = torch.optim.AdamW(model.parameters(), lr=train_cfg.learning_rate, betas=(0.9, 0.999),
                                  eps=1e-8, weight_decay=train_cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor(train_cfg))
    return optimizer, scheduler


def train_step(model, optimizer, scheduler, batch, stats, train_cfg: TrainConfig) -> torch.Tensor:
    """One optimiser step on a given batch: forward, backward, clip, AdamW, schedule. Returns
    the loss (a 0-d tensor; reading it with ``.item()`` would synchronise every step)."""
    model.train()
    loss = action_loss(model.cfg, model(batch, stats), batch)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if train_cfg.grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(model.parameters(), train_cfg.grad_clip)
    optimizer.step()
    scheduler.step()
    return loss.detach()


def torch_stats(stats: Mapping[str, np.ndarray], device="cpu") -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(np.array(v), device=device) for k, v in stats.items()}


def torch_batch(batch: Mapping[str, Any], device="cpu") -> dict[str, torch.Tensor]:
    """A batch dict of arrays (NumPy or JAX) as torch tensors, in the dtypes the model reads."""
    out = {}
    for k, v in batch.items():
        a = np.asarray(v)
        if k in ("timesteps",) or (k == "actions" and a.dtype.kind in "iu"):
            a = a.astype(np.int64)
        elif k == "states" and a.dtype.kind in "iu":
            a = a.astype(np.int64)  # tile ids / images index or are cast inside the model
        out[k] = torch.as_tensor(a, device=device)
    return out


# -- reference-style host sampling ------------------------------------------------------------

def discount_cumsum(x: np.ndarray, gamma: float) -> np.ndarray:
    out = np.zeros_like(x)
    out[-1] = x[-1]
    for t in reversed(range(x.shape[0] - 1)):
        out[t] = x[t] + gamma * out[t + 1]
    return out


class ReferenceSampler:
    """The official code's ``get_batch``: per window, a Python loop that picks a trajectory in
    proportion to its length and a start uniformly within it, slices K steps, recomputes the
    return-to-go from the start, left-pads with zeros, and concatenates on the host.

    The trajectories are kept as the official datasets hold them: one dict of arrays each, with
    the feedback embedding stored per step (``lang_table[lang_ids]`` materialised).
    """

    def __init__(self, dataset, context_len: int, return_scale: float, seed: int = 0, device="cpu"):
        self.K, self.scale, self.device = context_len, return_scale, device
        self.rng = np.random.default_rng(seed)
        lengths = dataset.lengths
        self.trajectories = []
        for i, L in enumerate(lengths):
            traj = {
                "observations": dataset.states[i, :L],
                "actions": dataset.actions[i, :L],
                "rewards": dataset.rewards[i, :L],
                "languages": dataset.lang_table[dataset.lang_ids[i, :L]],
                "task": dataset.task_table[dataset.task_ids[i]],
            }
            if dataset.obs_text_ids is not None:
                traj["obs_text"] = dataset.lang_table[dataset.obs_text_ids[i, :L]]
            self.trajectories.append(traj)
        self.p_sample = lengths / lengths.sum()

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        K = self.K
        picks = self.rng.choice(len(self.trajectories), size=batch_size, replace=True, p=self.p_sample)
        columns = {k: [] for k in ("task", "states", "actions", "rtg", "lang", "timesteps", "mask")}
        has_obs_text = "obs_text" in self.trajectories[0]
        if has_obs_text:
            columns["obs_text"] = []
        for i in picks:
            traj = self.trajectories[int(i)]
            si = int(self.rng.integers(0, traj["rewards"].shape[0]))
            s = traj["observations"][si:si + K]
            tlen = s.shape[0]
            pad = K - tlen

            def left_pad(x):
                return np.concatenate([np.zeros((pad, *x.shape[1:]), x.dtype), x], axis=0)

            columns["states"].append(left_pad(s)[None])
            columns["actions"].append(left_pad(traj["actions"][si:si + K])[None])
            columns["lang"].append(left_pad(traj["languages"][si:si + K])[None])
            if has_obs_text:
                columns["obs_text"].append(left_pad(traj["obs_text"][si:si + K])[None])
            rtg = discount_cumsum(traj["rewards"][si:], 1.0)[:tlen] / self.scale
            columns["rtg"].append(left_pad(rtg.astype(np.float32))[None])
            columns["timesteps"].append(left_pad(np.arange(si, si + tlen))[None])
            columns["mask"].append(np.concatenate([np.zeros(pad, bool), np.ones(tlen, bool)])[None])
            columns["task"].append(traj["task"][None])
        return torch_batch({k: np.concatenate(v, axis=0) for k, v in columns.items()}, self.device)


# -- reference-style evaluation ---------------------------------------------------------------

@torch.no_grad()
def get_action(model: TorchLTDT, history: Mapping[str, list], task: np.ndarray, stats, device="cpu"):
    """The official ``get_action``: the last K steps of one episode's history, left-padded to K,
    through a batch-1 forward; the outputs at the last step (one [n_h] logit vector per head)."""
    K = model.cfg.context_len
    window = {k: np.stack(v[-K:]) for k, v in history.items()}
    n = window["rtg"].shape[0]
    batch = {k: np.concatenate([np.zeros((K - n, *v.shape[1:]), v.dtype), v])[None] for k, v in window.items()}
    batch["mask"] = (np.arange(K) >= K - n)[None]
    batch["task"] = np.asarray(task, np.float32)[None]
    out = model(torch_batch(batch, device), stats)
    if model.cfg.action_heads:
        return [l[0, -1].cpu().numpy() for l in out["logits"]]
    return out["action"][0, -1].cpu().numpy()


def choose_action(cfg: ModelConfig, head_logits, info: Mapping) -> np.ndarray:
    """Argmax per head, or the admissible action the heads score highest (as ``ModelPolicy``)."""
    if not cfg.action_heads:
        return np.asarray(head_logits)
    log_probs = [l - np.logaddexp.reduce(l) for l in head_logits]
    admissible = info.get("admissible")
    if admissible is not None and len(admissible):
        rows = np.asarray(admissible)
        score = sum(log_probs[i][rows[:, i]] for i in range(len(log_probs)))
        return rows[int(np.argmax(score))]
    return np.array([int(np.argmax(l)) for l in log_probs])


def evaluate_reference(
    make_env: Callable[[], Any],
    episode_seeds: Sequence[int],
    model: TorchLTDT,
    stats: Mapping[str, torch.Tensor],
    *,
    encode: Callable[[str], np.ndarray],
    target_return: float,
    return_scale: float,
    max_steps: int,
    teacher=None,
    observation_text: bool = False,
    device="cpu",
) -> dict:
    """Episodes one at a time, a batch-1 forward per step (the official evaluator's loop).

    ``encode(text) -> [D]`` embeds one sentence; pass the Sentence-BERT model's own encode to
    re-encode every step's feedback as the official code does, or a memoised one. ``teacher``
    (an ``ltdt_jax.teachers`` teacher, driven with one environment) words the feedback; without
    one the feedback is the empty sentence. Returns env steps, wall time and the seconds spent
    in the model and in the encoder.
    """
    model.eval()
    steps, model_seconds, encode_seconds, returns = 0, 0.0, 0.0, []
    started = time.perf_counter()
    env = make_env()
    A = len(model.cfg.action_heads) or model.cfg.continuous_action_dim

    def timed_encode(text: str) -> np.ndarray:
        nonlocal encode_seconds
        t0 = time.perf_counter()
        v = np.asarray(encode(text), np.float32)
        encode_seconds += time.perf_counter() - t0
        return v

    def words(info, last_action):
        if teacher is None:
            return ""
        h, f = teacher([info], None if last_action is None else [last_action], np.ones(1, bool))[0]
        from envs.pools import join_parts

        return join_parts(h, f)

    for seed in episode_seeds:
        obs, info = env.reset(seed=int(seed))
        if teacher is not None:
            teacher.reset(1, int(seed))
        task = timed_encode(info["task"])
        history = {k: [] for k in ("states", "actions", "rtg", "lang", "timesteps")}
        if observation_text:
            history["obs_text"] = []
        rtg, total, lang = target_return / return_scale, 0.0, timed_encode(words(info, None))
        for t in range(max_steps):
            history["states"].append(np.asarray(obs))
            history["rtg"].append(np.float32(rtg))
            history["lang"].append(lang)
            history["timesteps"].append(t)
            history["actions"].append(np.zeros(A, np.int64 if model.cfg.action_heads else np.float32))
            if observation_text:
                history["obs_text"].append(timed_encode(str(info.get("observation_text", ""))))
            t0 = time.perf_counter()
            action = choose_action(model.cfg, get_action(model, history, task, stats, device), info)
            model_seconds += time.perf_counter() - t0
            history["actions"][-1] = action
            env_action = int(action[0]) if (model.cfg.action_heads and A == 1) else action
            obs, reward, terminated, truncated, info = env.step(env_action)
            steps += 1
            total += reward
            rtg -= reward / return_scale
            if terminated or truncated:
                break
            lang = timed_encode(words(info, action))
        returns.append(total)
    if hasattr(env, "close"):
        env.close()
    return {"env_steps": steps, "seconds": time.perf_counter() - started, "model_seconds": model_seconds,
            "encode_seconds": encode_seconds, "mean_return": float(np.mean(returns)) if returns else float("nan")}


# -- weights from the Flax model --------------------------------------------------------------

def load_flax_params(model: TorchLTDT, params: Mapping) -> None:
    """Copy ``ltdt_jax.model`` parameters (one seed, unstacked) into ``model`` in place."""
    cfg = model.cfg

    def t(x):
        return torch.as_tensor(np.array(x, dtype=np.float32))

    def dense(layer: nn.Linear, p):
        p = p.get("dense", p)  # Dense2D wraps an nn.Dense named "dense"
        layer.weight.data.copy_(t(p["kernel"]).T)
        if "bias" in p:
            layer.bias.data.copy_(t(p["bias"]))

    def norm(layer: nn.LayerNorm, p):
        layer.weight.data.copy_(t(p["scale"]))
        layer.bias.data.copy_(t(p["bias"]))

    model.embed_timestep.weight.data.copy_(t(params["timestep"]["embedding"]))
    dense(model.embed_task, params["task"])
    dense(model.embed_return, params["rtg"])
    dense(model.embed_lang, params["lang"])
    if cfg.obs_text:
        dense(model.embed_obs_text, params["obs_text"])
    if cfg.action_heads:
        for i, emb in enumerate(model.embed_action):
            emb.weight.data.copy_(t(params[f"action_{i}"]["embedding"]))
    else:
        dense(model.embed_action, params["action"])
    dense(model.predict_action, params["head"])
    norm(model.embed_ln, params["ln_embed"])
    norm(model.ln_f, params["ln_final"])

    enc, p = model.embed_state, params["state"]
    if cfg.state_encoder in ("linear", "mlp"):
        if cfg.state_encoder == "mlp":
            dense(enc.hidden, p["hidden"])
        dense(enc.out, p["out"])
    else:
        for i, conv in enumerate(enc.convs):
            conv.weight.data.copy_(t(p[f"conv_{i}"]["kernel"]).permute(3, 2, 0, 1))  # HWIO -> OIHW
            conv.bias.data.copy_(t(p[f"conv_{i}"]["bias"]))
        # Flax flattens the last feature map as (H, W, C), torch as (C, H, W): reorder the rows.
        h, w, c = cnn_feature_shape(cfg, enc.image_shape)
        kernel = t(p["cnn_dense"]["kernel"]).reshape(h, w, c, -1).permute(2, 0, 1, 3).reshape(h * w * c, -1)
        enc.cnn_dense.weight.data.copy_(kernel.T)
        enc.cnn_dense.bias.data.copy_(t(p["cnn_dense"]["bias"]))
        dense(enc.out, p["out"])

    C = cfg.embed_dim
    for i, block in enumerate(model.blocks):
        b = params[f"block_{i}"]
        norm(block.ln_1, b["ln_1"])
        norm(block.ln_2, b["ln_2"])
        block.attn.c_attn.weight.data.copy_(t(b["attn"]["qkv"]["dense"]["kernel"]).T)
        # The Flax model has query and value biases only (a key bias cannot change the output).
        qv = t(b["attn"]["qv_bias"])
        block.attn.c_attn.bias.data.copy_(torch.cat([qv[:C], torch.zeros(C), qv[C:]]))
        dense(block.attn.c_proj, b["attn"]["proj"])
        dense(block.mlp.c_fc, b["fc"])
        dense(block.mlp.c_proj, b["fc_out"])


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
