"""Success of the scripted expert itself on MetaWorld assembly, without and with the evaluation disturbances,
over the 100 evaluation episodes of the medium preset (the ceiling an imitating agent can reach).

    HF_HUB_OFFLINE=1 python results/metaworld-expert-ceiling/expert_ceiling.py
"""
import numpy as np

from envs.registry import get_spec
from ltdt_jax.evaluate import ExpertPolicy, evaluate


class NoEncoder:
    """The expert reads no language: every sentence embeds to zeros."""

    dim = 4

    def encode(self, texts):
        return np.zeros((len(texts), self.dim), np.float32)

    def encode_parts(self, parts, combine="join"):
        return np.zeros((len(parts), self.dim), np.float32)


spec = get_spec("metaworld")
seeds = [1_000_000 + i for i in range(100)]
for task_set in ("rq1", "rq1_disturbed"):
    r = evaluate("metaworld", ExpertPolicy(1), seeds, NoEncoder(), env_kwargs=spec.tasks[task_set].env_kwargs,
                 target_return=1.0, return_scale=1.0, context_len=2, progress=False, max_envs=50)
    print(task_set, "expert success", r.overall["success"]["mean"], "mean length", r.overall["length"]["mean"], flush=True)
