"""Learned agents against their baselines, end to end: train, evaluate, tabulate, plot.

* Excite: an agent trained on the ``excite`` task (``ExcitationReward``) against every
  hand-made excitation policy run at the agent's own input RMS, on held-out seeds (the
  evaluation scenarios of ``impulsive-gym evaluate``), by median time to 2 % and median
  final errors.
* Use: agents trained on the ``control`` task with the estimates in the observation and
  without, same algorithm and budget, by mean return over held-out seeds and parameter
  draws (spread: the std over the seeds, and over the training seeds).

Writes ``results/agents/{excite,control}.md``, the plots and the models
(``results/agents/models/...``; ``impulsive-gym evaluate --policy agent:PATH`` takes
them). Run: ``python benchmarks/bench_agents.py [--excite-algo sac]
[--excite-timesteps 100000] [--control-algo ppo] [--control-timesteps 100000]
[--excite ID ...] [--control ID ...] [--train-seeds 5] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from impulsive_gym.agents import POLICIES
from impulsive_gym.agents.evaluation import run_episode, summarize
from impulsive_gym.agents.training import resolve, train

EXCITE_PLANTS = ("impulsive/FrictionPendulum-v0", "impulsive/BouncingBall-v0")
CONTROL_PLANTS = (
    "impulsive/FrictionPendulum-v0",
    "impulsive/RockingBlock-v0",
    "impulsive/Thermostat-v0",
    "impulsive/BouncingBall-v0",
)
EVAL_SEEDS = tuple(range(1000, 1005))
CONTROL_EVAL_SEEDS = tuple(range(1000, 1010))  # per training seed (parameters drawn anew)


def short(env_id: str) -> str:
    """``FrictionPendulum`` from ``impulsive/FrictionPendulum-v0``."""
    return env_id.split("/")[1].removesuffix("-v0")


def excite(env_id: str, algo: str, timesteps: int, out: Path, seed: int) -> list[dict]:
    """Train an excitation agent; run it and the hand-made policies at its RMS."""
    spec = resolve(env_id, algo, "excite", timesteps=timesteps, seed=seed)
    folder = out / "models" / f"{short(env_id)}-excite-{algo}-s{seed}"
    result = train(spec, folder, eval_seeds=())
    agent = [run_episode(env_id, f"agent:{result.model_path}", seed=s) for s in EVAL_SEEDS]
    rms = float(np.median([r.input_rms for r in agent]))
    rows = [_row(agent)]
    rows[0]["policy"] = f"learned {algo} ({timesteps} steps, {result.seconds:.0f} s)"
    for name in POLICIES:
        if name == "zero":
            continue
        try:
            runs = [run_episode(env_id, name, seed=s, input_rms=rms) for s in EVAL_SEEDS]
        except ValueError as exc:  # e.g. a peak the actuator would clip at this RMS
            print(f"{name} at RMS {rms:.3g}: {exc}", flush=True)
            continue
        rows.append(_row(runs))
    return rows


def _row(results) -> dict:
    """The summary row of one policy, with the median time to 2 % counting "never" as inf.

    (``summarize`` leaves "never" out of its median and counts it in ``converged``; a
    policy that converges more often can then show a later median.)
    """
    row = summarize(results)[0]
    times = [r.time_to_2pct if math.isfinite(r.time_to_2pct) else math.inf for r in results]
    row["t2_never_inf"] = float(np.median(times))
    return row


def _control_run(job: tuple[str, str, int, bool, int, str]) -> dict:
    """Train one control agent and return its held-out evaluation."""
    env_id, algo, timesteps, estimates, seed, out = job
    spec = resolve(env_id, algo, "control", estimates=estimates, timesteps=timesteps, seed=seed)
    tag = "est" if estimates else "noest"
    folder = Path(out) / "models" / f"{short(env_id)}-control-{algo}-{tag}-s{seed}"
    result = train(spec, folder, eval_seeds=CONTROL_EVAL_SEEDS)
    return {"evaluation": result.evaluation, "seconds": result.seconds}


def _run_job(job: tuple) -> Any:
    """One job of :func:`run_jobs`: ``("excite", args)`` or ``("control", args)``."""
    kind, args = job
    return excite(*args) if kind == "excite" else _control_run(args)


def run_jobs(jobs: list[tuple], workers: int) -> list:
    """The jobs' results, in order, on ``workers`` processes (each with one torch thread).

    Every run is seeded, so the numbers do not depend on ``workers``.
    """
    if workers <= 1:
        return [_run_job(job) for job in jobs]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    spawn = multiprocessing.get_context("spawn")  # no fork of a process holding torch
    with ProcessPoolExecutor(max_workers=workers, mp_context=spawn) as pool:
        return list(pool.map(_run_job, jobs))


def control_jobs(
    env_id: str, algo: str, timesteps: int, out: Path, seeds: tuple[int, ...]
) -> list[tuple]:
    """The trainings of the control comparison: with and without estimates, per seed."""
    return [
        ("control", (env_id, algo, timesteps, estimates, seed, str(out)))
        for estimates in (True, False)
        for seed in seeds
    ]


def summarize_control(env_id: str, algo: str, jobs: list[tuple], results: list[dict]) -> list[dict]:
    """The control table's two rows of a plant from its jobs' results."""
    rows = []
    for estimates in (True, False):
        mine = [r for (_, job), r in zip(jobs, results, strict=True) if job[3] == estimates]
        means = [r["evaluation"]["mean_return"] for r in mine]
        all_returns = [x for r in mine for x in r["evaluation"]["returns"]]
        rows.append(
            {
                "env_id": env_id,
                "agent": f"{algo} {'with' if estimates else 'without'} estimates",
                "mean_return": float(np.mean(all_returns)),
                "std_over_episodes": float(np.std(all_returns)),
                "std_over_training_seeds": float(np.std(means)),
                "seed_means": means,
                "training_seeds": len(mine),
                "episodes": len(all_returns),
                "train_seconds": float(sum(r["seconds"] for r in mine)),
            }
        )
    return rows


def _fmt(value, pct=False):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{100 * value:.3g} %" if pct else f"{value:.3g}"


def write_excite(rows: list[dict], path: Path, timesteps: int) -> None:
    """The excite table (markdown)."""
    lines = [
        f"# Learned excitation vs hand-made policies at equal input RMS ({timesteps} steps)",
        "",
        f"Medians over the held-out seeds {list(EVAL_SEEDS)}; the scenario's higher noise.",
        "",
        "| plant | policy | input RMS | t to 2 % [s] (never = inf) | within 2 % | stage 1 "
        "| refined |",
        "|-------|--------|-----------|----------------------------|------------|---------"
        "|---------|",
    ]
    for r in rows:
        lines.append(
            f"| {short(r['env_id'])} | {r['policy']} | {_fmt(r['input_rms'])} "
            f"| {_fmt(r['t2_never_inf'])} | {r['converged']}/{r['episodes']} "
            f"| {_fmt(r['error_stage1'], True)} | {_fmt(r['error_refined'], True)} |"
        )
    path.write_text("\n".join(lines) + "\n")


def write_control(rows: list[dict], path: Path, timesteps: int) -> None:
    """The control table (markdown)."""
    lines = [
        f"# Control agents with and without the estimates ({timesteps} steps each)",
        "",
        "Return of the plant's own reward under parameter randomisation, held-out seeds "
        f"{CONTROL_EVAL_SEEDS[0]}-{CONTROL_EVAL_SEEDS[-1]} for each training seed.",
        "",
        "| plant | agent | mean return | std (episodes) | std (training seeds) "
        "| training-seed means | episodes | train time [s] |",
        "|-------|-------|-------------|----------------|----------------------"
        "|---------------------|----------|----------------|",
    ]
    for r in rows:
        seed_means = ", ".join(f"{m:.3g}" for m in r["seed_means"])
        lines.append(
            f"| {short(r['env_id'])} | {r['agent']} | {r['mean_return']:.4g} "
            f"| {r['std_over_episodes']:.3g} | {r['std_over_training_seeds']:.3g} "
            f"| {seed_means} | {r['episodes']} | {r['train_seconds']:.0f} |"
        )
    path.write_text("\n".join(lines) + "\n")


def plot(excite_rows: list[dict], control_rows: list[dict], out: Path) -> None:
    """Bar charts of the two comparisons."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plants = sorted({r["env_id"] for r in excite_rows})
    if plants:
        fig, axes = plt.subplots(1, len(plants), figsize=(6 * len(plants), 3.8), squeeze=False)
        for ax, env_id in zip(axes[0], plants, strict=True):
            rs = [r for r in excite_rows if r["env_id"] == env_id]
            names = [r["policy"].split(" (")[0] for r in rs]
            vals = [100 * r["error_stage1"] if math.isfinite(r["error_stage1"]) else 0 for r in rs]
            ax.bar(names, vals, color=["C3"] + ["C0"] * (len(rs) - 1))
            ax.set_ylabel("median stage-1 error [%]")
            ax.set_title(f"{short(env_id)}: at the learned policy's input RMS", fontsize=9)
            ax.tick_params(axis="x", rotation=30)
        fig.tight_layout()
        fig.savefig(out / "excite.png", dpi=100)
        plt.close(fig)
    plants = sorted({r["env_id"] for r in control_rows})
    if plants:
        fig, axes = plt.subplots(1, len(plants), figsize=(5 * len(plants), 3.8), squeeze=False)
        for ax, env_id in zip(axes[0], plants, strict=True):
            rs = [r for r in control_rows if r["env_id"] == env_id]
            ax.bar(
                [r["agent"].split(" ", 1)[1] for r in rs],
                [r["mean_return"] for r in rs],
                yerr=[r["std_over_episodes"] for r in rs],
                capsize=4,
            )
            ax.set_ylabel("mean return [-]")
            ax.set_title(f"{short(env_id)}: control under randomisation", fontsize=9)
        fig.tight_layout()
        fig.savefig(out / "control.png", dpi=100)
        plt.close(fig)


def main() -> None:
    """Run both comparisons and write the tables and plots."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--excite-algo", default="sac")
    parser.add_argument("--excite-timesteps", type=int, default=100_000)
    parser.add_argument("--control-algo", default="ppo")
    parser.add_argument("--control-timesteps", type=int, default=100_000)
    parser.add_argument("--excite", nargs="*", default=list(EXCITE_PLANTS))
    parser.add_argument("--control", nargs="*", default=list(CONTROL_PLANTS))
    parser.add_argument("--train-seeds", type=int, default=5, help="control: seeds per agent")
    parser.add_argument(
        "--workers", type=int, default=1, help="trainings run in parallel processes"
    )
    parser.add_argument("--out", type=Path, default=Path("results/agents"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    seeds = tuple(range(args.train_seeds))
    jobs = [
        ("excite", (env_id, args.excite_algo, args.excite_timesteps, args.out, 0))
        for env_id in args.excite
    ]
    per_plant = {
        env_id: control_jobs(env_id, args.control_algo, args.control_timesteps, args.out, seeds)
        for env_id in args.control
    }
    for plant_jobs in per_plant.values():
        jobs += plant_jobs
    results = iter(run_jobs(jobs, args.workers))
    excite_rows = [row for _ in args.excite for row in next(results)]
    control_rows_all = []
    for env_id, plant_jobs in per_plant.items():
        mine = [next(results) for _ in plant_jobs]
        control_rows_all += summarize_control(env_id, args.control_algo, plant_jobs, mine)
    print(f"trained and evaluated in {time.perf_counter() - start:.0f} s", flush=True)
    write_excite(excite_rows, args.out / "excite.md", args.excite_timesteps)
    write_control(control_rows_all, args.out / "control.md", args.control_timesteps)
    (args.out / "rows.json").write_text(
        json.dumps({"excite": excite_rows, "control": control_rows_all}, indent=2, default=str)
    )
    plot(excite_rows, control_rows_all, args.out)
    print((args.out / "excite.md").read_text())
    print((args.out / "control.md").read_text())
    print(f"({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
