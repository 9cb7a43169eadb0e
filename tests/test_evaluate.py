"""The batched evaluator: expert replay, masking of finished episodes, metrics, teacher hook."""
import numpy as np
import pytest

from envs.registry import get_spec
from ltdt_jax.evaluate import ExpertPolicy, evaluate, summarise, t95
from ltdt_jax.teachers import make_teacher


class RandomPolicy:
    def __init__(self, num_agents, seed=0):
        self.num_agents, self.rng = num_agents, np.random.default_rng(seed)

    def __call__(self, context, infos):
        assert context["states"].shape[:2] == (self.num_agents, len(infos) // self.num_agents)
        return self.rng.integers(0, 4, (len(infos), 1))


class RecordingTeacher:
    """Counts calls and checks the evaluator's side of the feedback-hook contract."""

    def __init__(self, inner):
        self.inner, self.calls, self.active_counts = inner, 0, []

    def reset(self, num_envs, seed):
        self.inner.reset(num_envs, seed)

    def __call__(self, infos, last_actions, active):
        assert (last_actions is None) == (self.calls == 0)
        self.calls += 1
        self.active_counts.append(int(active.sum()))
        return self.inner(infos, last_actions, active)


def test_expert_replay_succeeds_every_time(encoder):
    report = evaluate("toy", ExpertPolicy(num_agents=2), list(range(40)), encoder, target_return=1.0,
                      return_scale=1.0, context_len=4, progress=False)
    assert len(report.episodes) == 80
    assert all(e["success"] == 1.0 for e in report.episodes)
    # the expert's path is the expert length, so the path-weighted return is the full return
    assert all(e["length"] == e["expert_length"] and e["path_weighted_return"] == 1.0 for e in report.episodes)
    assert report.overall["success"]["mean"] == 1.0 and report.overall["success"]["n"] == 2


def test_finished_episodes_are_masked_and_metrics_add_up(encoder):
    spec = get_spec("toy")
    teacher = RecordingTeacher(make_teacher("aligned", spec, setting="pool_hf"))
    report = evaluate("toy", RandomPolicy(3), list(range(25)), encoder, teacher=teacher, target_return=1.0,
                      return_scale=1.0, context_len=4, progress=False)
    lengths = np.array([e["length"] for e in report.episodes])
    assert lengths.max() <= spec.max_episode_steps and lengths.min() >= 1
    # active envs only ever decrease, and the teacher was asked once per step plus once at reset
    assert all(a >= b for a, b in zip(teacher.active_counts, teacher.active_counts[1:]))
    assert teacher.calls == lengths.max() or teacher.calls == lengths.max() + 1
    for e in report.episodes:
        assert e["success"] == (e["return"] > 0)
        if e["success"]:
            assert e["path_weighted_return"] == pytest.approx(e["expert_length"] / max(e["length"], e["expert_length"]))
    agent0 = [e["success"] for e in report.episodes if e["agent"] == 0]
    assert report.per_agent[0]["success"] == pytest.approx(np.mean(agent0))
    # all agents saw the same episode seeds
    seeds = [[e["episode_seed"] for e in report.episodes if e["agent"] == a] for a in range(3)]
    assert seeds[0] == seeds[1] == seeds[2]


def test_summary_statistics():
    s = summarise([1.0, 2.0, 3.0, 4.0, 5.0])
    assert s["mean"] == 3.0 and s["std"] == pytest.approx(np.std([1, 2, 3, 4, 5], ddof=1))
    assert s["ci95"] == pytest.approx(2.776 * s["std"] / np.sqrt(5))
    assert t95(100) == 1.96 and np.isnan(summarise([1.0])["ci95"])


@pytest.mark.parametrize("encoder_kind", [pytest.param("cnn", marks=pytest.mark.slow), "tiles"])  # cnn: 12 s of compiling
def test_image_policies_encode_only_the_newest_state_and_match_a_full_recompute(encoder_kind):
    """The policy's state-embedding cache (a K-fold saving for image encoders) changes no output."""
    import jax

    from ltdt_jax import model as ltdt_model
    from ltdt_jax.config import ModelConfig
    from ltdt_jax.evaluate import ModelPolicy, _policy_fn

    shape = (3, 3) if encoder_kind == "tiles" else (8, 8, 3)
    cfg = ModelConfig(state_shape=shape, action_heads=(4, 2), lang_dim=8, embed_dim=16, n_layers=1, context_len=3,
                      max_timestep=32, state_encoder=encoder_kind, cnn_channels=(4, 4), cnn_hidden=8)
    rng = np.random.default_rng(0)
    _, stats = ltdt_model.dummy_inputs(cfg)  # the tile size init_params assumes
    if encoder_kind == "tiles":
        stats["atlas"] = rng.integers(0, 255, (5, *np.shape(stats["atlas"])[1:])).astype(np.uint8)
    stats = {k: np.asarray(v) for k, v in stats.items()}
    S, E, K = 2, 3, cfg.context_len
    params = jax.vmap(lambda k: ltdt_model.init_params(k, cfg))(jax.random.split(jax.random.key(1), S))
    policy = ModelPolicy(cfg, params, stats)
    assert policy.caches_states

    def new_state():
        if encoder_kind == "tiles":
            return rng.integers(0, 5, (S, E, *shape)).astype(np.uint8)
        return rng.standard_normal((S, E, *shape)).astype(np.float32)

    first = new_state()
    ctx = {"states": np.zeros((S, E, K, *shape), first.dtype), "actions": np.zeros((S, E, K, 2), np.int32),
           "rtg": np.ones((S, E, K), np.float32), "lang": np.zeros((S, E, K, 8), np.float32),
           "timesteps": np.zeros((S, E, K), np.int32), "mask": np.zeros((S, E, K), bool),
           "task": rng.standard_normal((S, E, 8)).astype(np.float32)}
    for t in range(6):
        for key in ("states", "actions", "rtg", "lang", "timesteps", "mask"):
            ctx[key][:, :, :-1] = ctx[key][:, :, 1:].copy()  # slide in place, as the evaluator does
        ctx["states"][:, :, -1] = first if t == 0 else new_state()
        ctx["lang"][:, :, -1] = rng.standard_normal((S, E, 8))
        ctx["timesteps"][:, :, -1], ctx["mask"][:, :, -1] = t, True
        ctx["actions"][:, :, -1] = rng.integers(0, 2, (S, E, 2))
        cached = policy.logits(ctx)
        full = _policy_fn(cfg)(params, ctx, policy.stats)
        for a, b in zip(cached, full):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    assert policy.calls == {"full": 1, "incremental": 5}
    # a context that is not the last one slid by a step is encoded in full
    ctx["states"] = new_state()[:, :, None].repeat(K, axis=2)
    policy.logits(ctx)
    assert policy.calls["full"] == 2


class LanguageDrivenPolicy:
    """Acts on the feedback it is given, so its episodes change if the teacher's words do."""

    num_agents = 2

    def __call__(self, context, infos):
        lang = context["lang"][:, :, -1]  # [S, E, D]
        return ((np.abs(lang).sum(-1) * 1e4).astype(np.int64) % 4).reshape(len(infos), 1)


@pytest.mark.parametrize("max_envs", [2, 7, 16])
def test_chunked_evaluation_equals_one_batch(encoder, max_envs):
    """Fewer environments alive at once (``max_envs``) gives the same episodes and teacher counts."""
    spec = get_spec("toy")
    runs = {}
    for chunks in (None, max_envs):
        teacher = make_teacher("simulated-human", spec)
        report = evaluate("toy", LanguageDrivenPolicy(), list(range(9)), encoder, teacher=teacher, target_return=1.0,
                          return_scale=1.0, context_len=4, progress=False, max_envs=chunks)
        runs[chunks] = report
    one, chunked = runs[None], runs[max_envs]
    assert chunked.episodes == one.episodes
    assert chunked.teacher_stats == one.teacher_stats
    assert chunked.overall == one.overall


def test_expert_policy_pads_finished_rows_of_multi_head_actions():
    rows = ExpertPolicy(1)(None, [{"expert_action": np.array([3, 1])}, {"expert_action": None}])
    assert rows.tolist() == [[3, 1], [0, 0]]
