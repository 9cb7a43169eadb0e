"""How much of the expert's next action (what the foresight names) the current state already
gives, per environment: a 1-nearest-neighbour map from the state to the expert's action, fitted on
the RQ1 training trajectories of the medium preset and scored on held-out ones.

If the state alone predicts the expert's action almost always, foresight tells a no-language
agent little that it cannot learn from the states and actions it is trained on; where it predicts
it often wrongly, the feedback carries what the state hides.

    HF_HUB_OFFLINE=1 python results/state-predicts-expert/analyse.py            # all three
    HF_HUB_OFFLINE=1 python results/state-predicts-expert/analyse.py --envs metaworld --trajectories 200

The trajectories are the medium preset's (seeds 0..N-1 of the rq1 task set, the sub-optimal
behaviour policy, as `rq1 --preset medium` generates them); every step counts, on track or not.
The last fifth of the trajectories is held out. States are standardised with the training steps'
mean and standard deviation. ALFWorld is left out: its state vector is three progress flags, and
what the agent reads of the game is the embedded text, which a nearest neighbour over raw text
does not measure.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE.parents[1]))  # the repository root, for ``experiments``
MEDIUM_TRAJECTORIES = {"metaworld": 200, "messenger": 1000, "homegrid": 100}


def steps(trajectories):
    """(states [N, F], expert actions [N] as strings) over every step."""
    states = np.concatenate([t.states.reshape(t.length, -1).astype(np.float32) for t in trajectories])
    experts = [" ".join(map(str, np.atleast_1d(np.asarray(a)).tolist())) for t in trajectories for a in t.expert_actions]
    return states, np.asarray(experts)


def nearest_neighbour_accuracy(train_x, train_y, test_x, test_y, chunk: int = 512) -> float:
    mean, std = train_x.mean(0), train_x.std(0)
    std[std == 0] = 1.0
    a, b = (train_x - mean) / std, (test_x - mean) / std
    a_sq = (a * a).sum(1)
    hits = 0
    for i in range(0, len(b), chunk):
        block = b[i:i + chunk]
        d = a_sq[None, :] - 2.0 * block @ a.T  # |x - y|^2 up to the test point's own norm
        hits += int((train_y[d.argmin(1)] == test_y[i:i + chunk]).sum())
    return hits / len(b)


def analyse(env: str, num: int, cache_root: Path) -> dict:
    from experiments.presets import TRAIN_ENV_KWARGS
    from ltdt_jax.generate import collect

    trajectories = collect(env, "rq1", range(num), env_kwargs=TRAIN_ENV_KWARGS.get(env),
                           cache_dir=cache_root / f"{env}-rq1", progress=True)
    cut = int(0.8 * len(trajectories))
    train_x, train_y = steps(trajectories[:cut])
    test_x, test_y = steps(trajectories[cut:])
    values, counts = np.unique(train_y, return_counts=True)
    majority = values[counts.argmax()]
    # exact repeats: training states met with more than one expert action
    by_state: dict[bytes, set] = {}
    for x, y in zip(train_x, train_y):
        by_state.setdefault(x.tobytes(), set()).add(y)
    ambiguous = sum(len(v) > 1 for v in by_state.values())
    return {"env": env, "trajectories": num, "train_steps": len(train_y), "test_steps": len(test_y),
            "state_features": int(train_x.shape[1]), "expert_actions_seen": int(len(values)),
            "nearest_neighbour_accuracy": round(nearest_neighbour_accuracy(train_x, train_y, test_x, test_y), 4),
            "majority_action_accuracy": round(float((test_y == majority).mean()), 4),
            "distinct_training_states": len(by_state), "states_with_several_expert_actions": ambiguous}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=list(MEDIUM_TRAJECTORIES), choices=list(MEDIUM_TRAJECTORIES))
    p.add_argument("--trajectories", type=int, default=None, help="per environment (default: the medium preset's)")
    p.add_argument("--cache", type=Path, default=Path("runs/state-predicts-expert"), help="rollout cache folder")
    p.add_argument("--out", type=Path, default=HERE / "results.json")
    args = p.parse_args(argv)
    rows = []
    for env in args.envs:
        row = analyse(env, args.trajectories or MEDIUM_TRAJECTORIES[env], args.cache)
        rows.append(row)
        print(json.dumps(row), flush=True)
    scratch = args.out.with_suffix(".tmp")
    scratch.write_text(json.dumps({"command": " ".join(["python", *sys.argv]), "rows": rows}, indent=1))
    scratch.replace(args.out)


if __name__ == "__main__":
    main()
