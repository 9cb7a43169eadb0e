"""The run directory of an experiment command and its stages: cached datasets, agents and
evaluations (``RunDirectory``).

A run directory holds

    .lock                             held by the command running in it (experiments/lock.py)
    config.json                       the command's arguments
    data/<key>/<setting>/             datasets (or, with --data-dir, a shared cache elsewhere)
    agents/<key>/                     one agent per (data, config): checkpoints, metrics.jsonl
    eval/<key>.json                   per-episode results of one (agent, teacher) evaluation
    results.json, results.csv, episodes.csv, summary.md, figure.png

Every stage is keyed by a hash of what determines it, written atomically, and skipped when it is
already there, so an interrupted sweep resumes with the same command; a half-trained agent
continues from its checkpoint. Keys hold content (a dataset's checksums), never paths, so a run
directory can be moved or copied; evaluation files carry a checksum, and a damaged one is computed
again.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from envs.homegrid.render import sprite_atlas
from envs.pools import load_pool
from envs.registry import get_spec
from experiments import from_minari
from experiments.checked_files import (digest, file_digest, read_checked_json, write_atomic, write_checked_json,
                                       write_json)
from experiments.error_exit import UsageError, remember_run_dir
from experiments.lock import lock_run_dir
from experiments.phase_times import PhaseTimes
from experiments.presets import (EVAL_ENV_KWARGS, EVAL_SEED_OFFSET, KEEP_SUCCESSFUL_ONLY, PROCESS_0_WAIT_S, SIZES,
                                 TEACHERS_VERSION, TRAIN_ENV_KWARGS)
from experiments.teacher_options import check_teacher_failures, resolve_teacher_options, teacher_key_options
from ltdt_jax import tblog
from ltdt_jax.config import ADAPT_OVERRIDES, PRESETS as MODEL_PRESETS, make_configs, to_dict
from ltdt_jax.data import DatasetError, content_checksums, load_dataset, write_dataset
from ltdt_jax.embedding import SentenceEncoder
from ltdt_jax.errors import disk_full
from ltdt_jax.generate import build_dataset, collect
from ltdt_jax.teachers import make_teacher


def run_dir_for(args, command: str) -> Path:
    name = f"{command}-{args.env}-{args.preset}"
    if getattr(args, "from_minari", None):  # a folder of its own: never the run the data was exported from
        name += "-minari-" + "-".join(n.replace("/", "_") for n in args.from_minari)
    run_dir = args.run_dir or Path("runs") / name
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        if not getattr(args, "coordinator", None):  # the processes of one multi-process run share it
            lock_run_dir(run_dir)
        config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
        write_json(run_dir / "config.json", {"command": command, **config})
    except OSError as err:
        if disk_full(err) is not None:
            raise
        raise UsageError(f"the run directory {run_dir} cannot be written ({type(err).__name__}: {err.strerror or err}) "
                         "in --run-dir: pass a folder you can write to") from None
    remember_run_dir(run_dir)
    return run_dir


class RunDirectory:
    """Everything a command shares: arguments, sizes, encoder, spec, run directory."""

    def __init__(self, args, command: str):
        self.args = args
        self.command = command
        self.times = PhaseTimes(lambda: getattr(self._encoder, "seconds", 0.0))
        from ltdt_jax.compile_cache import setup as setup_compile_cache  # JAX (start-up speed); before the first jit

        self.compile_cache = setup_compile_cache(not getattr(args, "no_compile_cache", False))
        self.spec = get_spec(args.env)
        sizes = SIZES[(args.preset, args.env)]
        self.sizes = sizes
        self.seeds = tuple(args.seeds) if args.seeds else sizes.seeds
        if args.parallel != "none":  # an impossible device layout fails now, before any work
            import jax  # JAX (start-up speed)

            from ltdt_jax.parallel import mesh_shape

            batch = getattr(args, "batch_size", None) or sizes.train_overrides.get(
                "batch_size", MODEL_PRESETS[sizes.model_preset]["train"]["batch_size"])
            try:
                mesh_shape(args.parallel, len(self.seeds), batch, jax.device_count())
            except ValueError as err:
                raise UsageError(f"--parallel {args.parallel}: {err} (--batch-size sets the batch size)") from None
        self.eval_episodes = args.eval_episodes or sizes.eval_episodes
        self.progress = not args.no_progress
        self._encoder = None
        self._trained_on: dict[Path, list[Path]] = {}  # agent dir -> its datasets (--eval-snap)
        self.pool_path = Path(args.pool) if args.pool else self.spec.pool_path
        self.pool = load_pool(self.pool_path)
        self.eval_pool_path = Path(getattr(args, "eval_pool", None) or self.pool_path)  # --eval-pool
        self.eval_pool = self.pool if self.eval_pool_path == self.pool_path else load_pool(self.eval_pool_path)
        self.train_voices = [Path(v) for v in getattr(args, "train_voice", None) or []]  # --train-voice
        # Last: the run directory (and its lock) exists only once every check has passed.
        self.run_dir = run_dir_for(args, command)
        self.data_root = Path(args.data_dir) if args.data_dir else self.run_dir / "data"

    @property
    def encoder(self):
        if self._encoder is None:
            self._encoder = SentenceEncoder(self.args.encoder, progress=self.progress)
        return self._encoder

    def protocol(self) -> dict:
        """How the agents were trained and evaluated, beside the sizes: every results file says it."""
        a = self.args
        evaluated = {t: self.spec.eval_task_set(t, not a.no_disturbances) for t in self.spec.eval_tasks}
        return {"eval_task_sets": evaluated, "train_silence": a.train_silence, "part_drop": a.part_drop,
                "pad_language": a.pad_language, "readout": a.readout, "state_norm": a.state_norm,
                "adapt_lr": a.adapt_lr, "train_steps": getattr(a, "train_steps", None),  # None: the preset's
                **self.voice_protocol()}

    def voice_protocol(self) -> dict:
        """Which pool worded the evaluation, and the training options for a new voice."""
        a = self.args
        return {"eval_pool": str(self.eval_pool_path), "eval_pool_digest": file_digest(self.eval_pool_path),
                "word_noise": getattr(a, "word_noise", 0.0), "mix_parts": getattr(a, "mix_parts", False),
                "pool_styles": getattr(a, "pool_styles", False), "train_voices": [str(v) for v in self.train_voices],
                "eval_snap": getattr(a, "eval_snap", 0)}

    def log(self, msg: str) -> None:
        print(f"[{self.command}] {msg}", file=sys.stderr, flush=True)

    # -- data ----------------------------------------------------------------------------------
    def setting_dir(self, setting: str) -> str:
        """A setting's dataset folder: the setting, then a suffix per data option that changes its
        language (none of them changes no language, so its data and agent are shared)."""
        o = self.language_options(setting)
        return (setting + (f"-silence{o['train_silence']:g}" if o["train_silence"] else "")
                + (f"-partdrop{o['part_drop']:g}" if o["part_drop"] else "")
                + (f"-noise{o['word_noise']:g}" if o["word_noise"] else "") + ("-mixed" if o["mix_parts"] else "")
                + ("-styles" if o["pool_styles"] else "")
                + (f"-voices{digest([file_digest(v) for v in self.train_voices])[:8]}" if self.voices_for(setting) else ""))

    def voices_for(self, setting: str) -> bool:
        """Whether --train-voice applies to ``setting`` (the pool settings)."""
        return bool(self.train_voices) and setting.startswith("pool_")

    def training_pool(self, setting: str):
        """The pool a setting's data is worded from: the training pool, with --train-voice's
        sentences in its train part for the pool settings."""
        if not self.voices_for(setting):
            return self.pool
        from envs.augment import with_train_voices

        return with_train_voices(self.pool, [load_pool(v) for v in self.train_voices])

    def language_options(self, setting: str) -> dict:
        """``build_dataset``'s language options for a setting, each only where it changes the
        language (none never; --part-drop and --mix-parts where both parts are said; --pool-styles
        pool settings)."""
        a, parts = self.args, setting.split("_")[-1]
        return {"train_silence": 0.0 if setting == "none" else a.train_silence,
                "part_drop": a.part_drop if parts == "hf" else 0.0,
                "word_noise": 0.0 if setting == "none" else getattr(a, "word_noise", 0.0),
                "mix_parts": getattr(a, "mix_parts", False) and parts == "hf",
                "pool_styles": getattr(a, "pool_styles", False) and setting.startswith("pool_")}

    def datasets(self, task_set: str, num: int, settings: Sequence[str], seed_offset: int = 0) -> dict[str, Path]:
        """Datasets of ``num`` trajectories of ``task_set`` for each language setting (cached)."""
        if self.args.from_minari:
            return from_minari.datasets(self, task_set, num, settings)
        env = self.args.env
        key_fields = {
            "env": env, "task_set": task_set, "num": num, "seed_offset": seed_offset,
            "env_kwargs": dict(TRAIN_ENV_KWARGS.get(env, {})), "encoder": self.args.encoder,
            "combine": self.args.combine, "pool": file_digest(self.pool_path),
            "keep_successful": env in KEEP_SUCCESSFUL_ONLY,
        }
        root = self.data_root / f"{env}-{task_set}-n{num}-{digest(key_fields)}"
        dirs = {s: self.setting_dir(s) for s in settings}
        wanted = [] if self.other_process_writes() else [
            s for s in settings if not (root / dirs[s] / "meta.json").is_file()]
        if wanted:
            with self.times("rollouts"):
                trajectories = self._trajectories(root, task_set, num, seed_offset)
            atlas = self.sprite_atlas()
            self.log(f"embedding language for {len(wanted)} setting(s) into {root}")
            for s in wanted:
                dataset = build_dataset(
                    trajectories, env, s, self.encoder, pool=self.training_pool(s), combine=self.args.combine, atlas=atlas,
                    **self.language_options(s),
                    extra_meta={"task_set": task_set, "generator": key_fields,
                                "kept_only_successful": env in KEEP_SUCCESSFUL_ONLY})
                write_dataset(dataset, root / dirs[s], overwrite=True)
        self.sync_processes(f"datasets {root.name}", written=[root / dirs[s] / "meta.json" for s in settings])
        for s in settings:
            load_dataset(root / dirs[s], verify_checksums=False)  # fail early on a damaged cache
        return {s: root / dirs[s] for s in settings}

    # -- several processes (--coordinator): process 0 writes the datasets, the others wait -----
    def other_process_writes(self) -> bool:
        if not self.args.coordinator:
            return False
        import jax  # JAX (start-up speed)

        return jax.process_index() != 0

    def sync_processes(self, name: str, written: Sequence[Path] = ()) -> None:
        """A barrier of every process; the others first poll the shared run directory until
        process 0 has written ``written``. Waiting inside the barrier instead fails when process 0's
        work is long: the first barrier opens Gloo's connections, which time out (seen with 2
        processes on a loaded 2-core machine)."""
        if not self.args.coordinator:
            return
        import jax  # JAX (start-up speed)
        from jax.experimental import multihost_utils

        deadline = time.monotonic() + PROCESS_0_WAIT_S
        while jax.process_index() != 0 and not all(Path(p).is_file() for p in written):
            if time.monotonic() > deadline:
                missing = next(str(p) for p in written if not Path(p).is_file())
                raise RuntimeError(
                    f"process {jax.process_index()} waited {PROCESS_0_WAIT_S} s for process 0 to write {missing} "
                    f"({name}): is process 0 running, and do all processes share this run directory (--run-dir)?")
            time.sleep(1.0)
        multihost_utils.sync_global_devices(name)

    def _trajectories(self, root: Path, task_set: str, num: int, seed_offset: int):
        keep_successful = self.args.env in KEEP_SUCCESSFUL_ONLY
        kept, next_seed = [], seed_offset
        # Generate in rounds until enough trajectories are kept (all of them, unless filtering).
        while len(kept) < num:
            need = num - len(kept)
            batch = max(need, int(need * 1.5)) if keep_successful else need
            seeds = range(next_seed, next_seed + batch)
            next_seed += batch
            trajs = collect(self.args.env, task_set, seeds, env_kwargs=TRAIN_ENV_KWARGS.get(self.args.env),
                            workers=self.args.workers, cache_dir=root / "rollouts", progress=self.progress)
            kept += [t for t in trajs if t.success or not keep_successful]
            if keep_successful and next_seed - seed_offset > 20 * num:
                raise RuntimeError(f"only {len(kept)} of {next_seed - seed_offset} trajectories succeeded")
        return kept[:num]

    def sprite_atlas(self):
        """HomeGrid's sprite atlas, which renders its tile ids (None in the other environments)."""
        if self.spec.name == "homegrid":
            return sprite_atlas()
        return None

    # -- agents --------------------------------------------------------------------------------
    def configs(self, dataset, adapt: bool = False):
        sizes, spec = self.sizes, self.spec
        model_overrides = dict(sizes.model_overrides, readout=self.args.readout, pad_language=self.args.pad_language,
                               state_norm=self.args.state_norm)
        if spec.name == "homegrid":
            model_overrides.setdefault("state_encoder", "tiles")
        if spec.observation_text:
            model_overrides.setdefault("obs_text", True)
        train_overrides = dict(sizes.train_overrides, return_scale=spec.return_scale, target_return=spec.target_return)
        steps = sizes.adapt_steps if adapt else sizes.train_steps
        if adapt:
            train_overrides.update(ADAPT_OVERRIDES.get(sizes.model_preset, {}))
            if self.args.adapt_lr is not None:
                train_overrides["learning_rate"] = self.args.adapt_lr
        if self.args.train_steps:
            steps = self.args.train_steps if not adapt else max(1, self.args.train_steps // 10)
        if steps:
            train_overrides["num_steps"] = steps
        if getattr(self.args, "batch_size", None) and not adapt:
            train_overrides["batch_size"] = self.args.batch_size
        if sizes.model_preset == "tiny" or adapt:
            # Small runs: warm up over a tenth of the run at most.
            n = train_overrides.get("num_steps", 0)
            if n:
                train_overrides["warmup_steps"] = min(train_overrides.get("warmup_steps", 10_000), max(1, n // 10))
        return make_configs(
            sizes.model_preset, state_shape=tuple(dataset.states.shape[2:]), action_heads=spec.action_heads,
            lang_dim=dataset.lang_table.shape[1], max_timestep=spec.max_episode_steps + 1,
            model_overrides=model_overrides, train_overrides=train_overrides,
        )

    def agent(self, name: str, dataset_path: Path, init_from: Path | None = None, adapt: bool = False) -> Path:
        """Train (or resume, or reuse) the agents of all seeds on a dataset; returns the agent dir."""
        from ltdt_jax.agent import load_agent  # JAX (start-up speed)
        from ltdt_jax.checkpoint import has_step
        from ltdt_jax.train import train

        try:
            dataset = load_dataset(dataset_path)
        except DatasetError as err:
            raise DatasetError(f"{err}, in dataset {dataset_path}: delete that folder to generate it again") from None
        model_cfg, train_cfg = self.configs(dataset, adapt=adapt)
        # Keyed on the dataset's content and the base agent's key, never on a path: a run directory
        # can be moved, copied or shared and is reused as it is.
        model_key = to_dict(model_cfg)
        if model_key["state_norm"] == "data":  # the only behaviour before the option: those agents keep their key
            del model_key["state_norm"]
        key = digest({"data": content_checksums(dataset_path), "model": model_key,
                      "train": to_dict(train_cfg), "seeds": self.seeds, "init": init_from.name if init_from else None})
        agent_dir = self.run_dir / "agents" / f"{name}-{key}"
        # --eval-snap: the sentences this agent trained on, its base agent's included.
        self._trained_on[agent_dir] = [dataset_path, *self._trained_on.get(init_from, [])]
        done = agent_dir / "DONE"
        if done.is_file() and self.finished(agent_dir, train_cfg.num_steps):
            return agent_dir
        init_params = None
        if init_from is not None:
            _, _, init_params, _, _ = load_agent(init_from / "checkpoints")
        self.log(f"training {name} ({len(self.seeds)} seeds, {train_cfg.num_steps} steps) in {agent_dir}")
        atlas = self.sprite_atlas() if model_cfg.state_encoder == "tiles" else None
        every = getattr(self.args, "eval_every", None)
        # --eval-every: training in slices (each resumes exactly where the last one saved), an
        # evaluation after each; without it one call, as before.
        for stop in [*(range(every, train_cfg.num_steps, every) if every else ()), None]:
            with self.times("training"):
                result = train(model_cfg, train_cfg, dataset, agent_dir, seeds=self.seeds, atlas=atlas,
                               init_params=init_params, extra_meta={"agent": name}, progress=self.progress,
                               log=self.log, tensorboard=tblog.enabled(self.args), stop_at=stop,
                               # Adaptation batches can be tiny (Messenger's is 1): lay them out as auto does.
                               parallel="auto" if adapt and self.args.parallel == "data" else self.args.parallel)
            compiling = getattr(result, "compile_seconds", 0.0)  # train's first chunk calls
            self.times.seconds["training"] -= compiling
            self.times.seconds["compile"] += compiling
            if stop is not None and has_step(agent_dir / "checkpoints", stop):  # (else evaluated and pruned before)
                self.evaluation(agent_dir, dataset.meta.get("task_set", "rq1"),
                                getattr(self.args, "teacher", None) or "simulated-human", step=stop)
        write_atomic(done, time.strftime("%Y-%m-%dT%H:%M:%S"))
        return agent_dir

    def finished(self, agent_dir: Path, num_steps: int) -> bool:
        """Whether a DONE agent still has its final checkpoint; if not, DONE is removed (and the
        agent trained again, from the latest checkpoint left, if any)."""
        from ltdt_jax.checkpoint import has_step  # JAX (start-up speed)

        if has_step(agent_dir / "checkpoints", num_steps):
            return True
        self.log(f"{agent_dir} is marked DONE but its checkpoint of step {num_steps} is missing; training it again")
        (agent_dir / "DONE").unlink()
        return False

    # -- evaluation ----------------------------------------------------------------------------
    def snapped_encoder(self, agent_dir: Path, k: int):
        """The encoder with feedback snapped onto the k nearest sentences ``agent_dir`` trained on."""
        from ltdt_jax.snap import SnappedEncoder, training_bank

        datasets = [load_dataset(path) for path in self._trained_on[agent_dir]]
        return SnappedEncoder(self.encoder, training_bank([d.lang_table for d in datasets],
                                                          [d.meta.get("silence_id", 0) for d in datasets]), k)

    def teacher(self, name: str, eval_pool: Path | None = None, **options):
        """The evaluation teacher ``name``, wording from the test split of ``eval_pool`` (default:
        --eval-pool, else the training pool)."""
        pool = self.eval_pool if eval_pool is None or Path(eval_pool) == self.eval_pool_path else load_pool(eval_pool)
        return make_teacher(name, self.spec, pool=pool, **resolve_teacher_options(self.args, name, options))

    def evaluation(self, agent_dir: Path, task_set: str, teacher: str, teacher_options: Mapping | None = None,
                   eval_offset: int = EVAL_SEED_OFFSET, eval_pool: Path | None = None,
                   env_overrides: Mapping[str, Any] | None = None, step: int | None = None) -> dict:
        """Per-episode results of every seed's agent with one teacher (cached by key), worded from
        the test split of ``eval_pool`` (default: --eval-pool, else the training pool);
        ``env_overrides`` are extra environment keyword arguments (part of the key when given);
        ``step`` evaluates the checkpoint of that train step instead of the last (--eval-every)."""
        from ltdt_jax.agent import checkpoint_reads_constant_std_as_one, load_agent  # JAX (start-up speed)
        from ltdt_jax.evaluate import ModelPolicy, evaluate

        options = resolve_teacher_options(self.args, teacher, teacher_options)
        snap = getattr(self.args, "eval_snap", 0)
        task_set = self.spec.eval_task_set(task_set, disturbances=not self.args.no_disturbances)
        eval_pool = Path(eval_pool) if eval_pool is not None else self.eval_pool_path
        # An agent whose checkpoint predates data.safe_std reads a constant feature with std 1 now:
        # its evaluations cached before then divided by 1e-6 and are not reused.
        fixed = {"constant_std_one": True} if checkpoint_reads_constant_std_as_one(agent_dir / "checkpoints") else {}
        key = digest({"agent": agent_dir.name, "task_set": task_set, "teacher": teacher, "options": teacher_key_options(options),
                      "episodes": self.eval_episodes, "offset": eval_offset, "encoder": self.args.encoder,
                      "pool": file_digest(eval_pool),  # the pool the teacher words its feedback from
                      "teachers": TEACHERS_VERSION, **({"env": dict(env_overrides)} if env_overrides else {}), **fixed,
                      **({"step": step} if step is not None else {}), **({"snap": snap} if snap else {})})
        out = self.run_dir / "eval" / f"{agent_dir.name}--{teacher}-{key}.json"
        cached = read_checked_json(out, self.log)
        if cached is not None and not (cached.get("teacher_stats") or {}).get("failures"):
            return cached
        if cached is not None:
            self.log(f"{out} holds an evaluation with failed teacher requests; asking the teacher again")
        model_cfg, train_cfg, params, stats, meta = load_agent(agent_dir / "checkpoints", step=step)
        env_kwargs = dict(self.spec.tasks[task_set].env_kwargs, **EVAL_ENV_KWARGS.get(self.args.env, {}),
                          **(env_overrides or {}))
        seeds = [eval_offset + i for i in range(self.eval_episodes)]
        teacher_obj = self.teacher(teacher, eval_pool=eval_pool, **options)
        with self.times("evaluation"):
            report = evaluate(
                self.args.env, ModelPolicy(model_cfg, params, stats), seeds,
                self.snapped_encoder(agent_dir, snap) if snap else self.encoder,
                teacher=teacher_obj, env_kwargs=env_kwargs,
                target_return=train_cfg.target_return, return_scale=train_cfg.return_scale,
                context_len=model_cfg.context_len, combine=self.args.combine, progress=self.progress,
                max_envs=self.args.eval_max_envs,
                workers=getattr(self.args, "eval_workers", None),
            )
        check_teacher_failures(teacher_obj)
        result = {"agent": agent_dir.name, "teacher": teacher, "teacher_options": options, "task_set": task_set,
                  "eval_pool": str(eval_pool), "episodes": report.episodes, "per_agent": report.per_agent,
                  "overall": report.overall, "teacher_stats": report.teacher_stats}
        if report.teacher_stats.get("failures"):  # tolerated in this run's results, but not kept: a rerun asks again
            self.log(f"{report.teacher_stats['failures']} of {report.teacher_stats['calls']} teacher requests failed; "
                     f"this evaluation is not kept as finished ({out.name})")
        else:
            write_checked_json(out, result)
        tblog.log_evaluation(agent_dir, result, meta["seeds"], train_cfg.num_steps if step is None else step,
                             tblog.enabled(self.args))
        return result
